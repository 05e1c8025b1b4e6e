"""Fetch pybullet's random_urdfs 500-999 (OBJ meshes) into the package cache, for issue 23's third-party mesh set.

    .venv/bin/python experiments/fetch_random_urdfs.py [--sdist FILE] [--dest DIR]

The pybullet 3.2.7 sdist on PyPI ships `pybullet_data/random_urdfs/000`-`999`: one OBJ per folder, whose URDF
scales it by 0.015 (so pass `--scale 0.015` to `--objects`). Only 500-999 are extracted: 000-499 are held out for
tests and never leave the archive. The sdist is fetched with `pip download --no-deps --no-binary :all:` into a
temporary folder unless `--sdist` names a copy already on disk; its SHA-256 is checked against the one PyPI lists
for 3.2.7. The meshes land in `$GATAC_JAX_CACHE/meshes/random_urdfs_500-999/NNN.obj` (default cache
~/.cache/gatac_jax), with `SOURCE.json` beside them (the sdist, its hash, the scale); nothing goes into the
repository. Prints the folder; bad input gives one `error:` line and exit 2.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

from gatac_jax.jax_setup import cache_root

VERSION = "3.2.7"
SDIST_SHA256 = "042879db8d101ac7590dee475fc6aded508b85fe1273fdbbfde1d88bd200e14f"  # pybullet-3.2.7.tar.gz on PyPI
SCALE = 0.015  # every random_urdfs URDF: <mesh filename="NNN.obj" scale="0.015 0.015 0.015"/>
FIRST, LAST = 500, 999  # 000-499 are held out: never extracted
EXPECTED = LAST - FIRST + 1
# The only copy in the sdist: examples/pybullet/gym/pybullet_data/random_urdfs/NNN/NNN.obj
MEMBER = re.compile(r"^pybullet-[^/]+/examples/pybullet/gym/pybullet_data/random_urdfs/(\d{3})/(\d{3})\.obj$")


def default_dest() -> Path:
    return cache_root() / "meshes" / f"random_urdfs_{FIRST}-{LAST}"


def download_sdist(folder: Path) -> Path:
    """`pip download`s the pybullet sdist into `folder` and returns its path (no build, no dependencies)."""
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--no-binary", ":all:", f"pybullet=={VERSION}",
           "-d", str(folder), "--quiet"]
    result = subprocess.run(cmd, capture_output=True, text=True)
    found = sorted(folder.glob(f"pybullet-{VERSION}.tar.gz"))
    if result.returncode != 0 or not found:
        last = (result.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"pip download of pybullet=={VERSION} failed (is the network reachable?): {last}")
    return found[0]


def sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def kept(name: str) -> str | None:
    """The mesh number of archive member `name` if it is an OBJ of 500-999, else None (000-499 included)."""
    m = MEMBER.match(name)
    if not m or m.group(1) != m.group(2):
        return None
    return m.group(1) if FIRST <= int(m.group(1)) <= LAST else None


def extract(sdist: Path, dest: Path) -> int:
    """Writes the OBJ files of 500-999 as dest/NNN.obj; returns how many. Reads members one by one, so that no
    held-out mesh is ever written to disk."""
    dest.mkdir(parents=True, exist_ok=True)
    count = 0
    with tarfile.open(sdist, "r:gz") as tar:
        for member in tar:
            number = kept(member.name)
            if number is None or not member.isfile():
                continue
            data = tar.extractfile(member).read()
            tmp = dest / f".{number}.obj.tmp"
            tmp.write_bytes(data)
            tmp.replace(dest / f"{number}.obj")  # whole files only, also if interrupted
            count += 1
    return count


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sdist", type=Path, help=f"a local pybullet-{VERSION}.tar.gz instead of downloading it")
    parser.add_argument("--dest", type=Path, default=None, help="output folder (default: in the package cache)")
    args = parser.parse_args(argv)
    dest = args.dest or default_dest()
    try:
        if args.sdist is not None and not args.sdist.is_file():
            raise RuntimeError(f"{args.sdist}: no such file")
        with tempfile.TemporaryDirectory() as tmp:
            sdist = args.sdist or download_sdist(Path(tmp))
            digest = sha256(sdist)
            if digest != SDIST_SHA256:
                raise RuntimeError(f"{sdist}: SHA-256 {digest} is not that of pybullet-{VERSION}.tar.gz on PyPI")
            count = extract(sdist, dest)
        if count != EXPECTED:
            raise RuntimeError(f"{sdist}: found {count} meshes of random_urdfs/{FIRST}-{LAST}, expected {EXPECTED}")
        (dest / "SOURCE.json").write_text(json.dumps({
            "source": f"pybullet-{VERSION}.tar.gz (PyPI sdist), pybullet_data/random_urdfs/{FIRST}-{LAST}",
            "sha256": SDIST_SHA256, "scale": SCALE, "count": count,
            "note": "000-499 are held out for tests and are not extracted; load with --scale 0.015"}, indent=1) + "\n")
    except (RuntimeError, OSError, tarfile.TarError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{count} meshes (scale {SCALE}) in {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
