"""Fetch pybullet's random_urdfs 500-999 (OBJ meshes) into the package cache, for issue 23's third-party mesh set.

    .venv/bin/python experiments/fetch_random_urdfs.py [--sdist FILE | --wheel FILE] [--dest DIR] [--heldout N]

The pybullet 3.2.7 sdist on PyPI ships `pybullet_data/random_urdfs/000`-`999`: one OBJ per folder, whose URDF
scales it by 0.015 (so pass `--scale 0.015` to `--objects`). Only 500-999 are extracted: 000-499 are held out for
tests and never leave the archive. The sdist is fetched with `pip download --no-deps --no-binary :all:` into a
temporary folder unless `--sdist` names a copy already on disk; its SHA-256 is checked against the one PyPI lists
for 3.2.7. `--wheel` reads a pybullet 3.2.7 wheel instead (any platform's: they ship the same
`pybullet_data/random_urdfs/NNN/NNN.obj` members), for a machine without the network; its SHA-256 is recorded,
not checked (the script holds only the sdist's), and whether its OBJs are byte for byte the sdist's was not
checked. The meshes land in `$GATAC_JAX_CACHE/meshes/random_urdfs_500-999/NNN.obj` (default cache
~/.cache/gatac_jax), with `SOURCE.json` beside them (the archive, its hash, the scale, the split); nothing goes
into the repository. `--heldout N` (default 50) also copies them into `split/train/` (500 - N meshes, for
training) and `split/heldout/` (N, for evaluating a run on meshes it never saw), drawn by a fixed seed; the top
folder keeps all 500 (the expert gate's set). Prints the folders; bad input gives one `error:` line and exit 2.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import random
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
import zipfile
from pathlib import Path

from gatac_jax.jax_setup import cache_root

VERSION = "3.2.7"
SDIST_SHA256 = "042879db8d101ac7590dee475fc6aded508b85fe1273fdbbfde1d88bd200e14f"  # pybullet-3.2.7.tar.gz on PyPI
SCALE = 0.015  # every random_urdfs URDF: <mesh filename="NNN.obj" scale="0.015 0.015 0.015"/>
FIRST, LAST = 500, 999  # 000-499 are held out: never extracted
EXPECTED = LAST - FIRST + 1
# The only copy in the sdist: examples/pybullet/gym/pybullet_data/random_urdfs/NNN/NNN.obj; in a wheel:
# pybullet_data/random_urdfs/NNN/NNN.obj
MEMBER = re.compile(r"^(?:pybullet-[^/]+/examples/pybullet/gym/)?pybullet_data/random_urdfs/(\d{3})/(\d{3})\.obj$")
HELDOUT = 50
SPLIT_SEED = 0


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


def _members(archive: Path):
    """(name, read) of every file member of an sdist (.tar.gz) or a wheel (.whl, a zip)."""
    if archive.suffix == ".whl":
        with zipfile.ZipFile(archive) as z:
            for info in z.infolist():
                if not info.is_dir():
                    yield info.filename, lambda info=info: z.read(info)
        return
    with tarfile.open(archive, "r:gz") as tar:
        for member in tar:
            if member.isfile():
                yield member.name, lambda member=member: tar.extractfile(member).read()


def extract(archive: Path, dest: Path) -> int:
    """Writes the OBJ files of 500-999 of an sdist or a wheel as dest/NNN.obj; returns how many. Reads members
    one by one and only those of 500-999, so that no held-out mesh is ever written to disk."""
    dest.mkdir(parents=True, exist_ok=True)
    count = 0
    for name, read in _members(archive):
        number = kept(name)
        if number is None:
            continue
        tmp = dest / f".{number}.obj.tmp"
        tmp.write_bytes(read())
        tmp.replace(dest / f"{number}.obj")  # whole files only, also if interrupted
        count += 1
    return count


def split(dest: Path, heldout: int, seed: int = SPLIT_SEED) -> dict[str, list[str]]:
    """Copies dest/NNN.obj into dest/split/train/ and dest/split/heldout/ (`heldout` meshes drawn with `seed`,
    the rest for training), replacing any earlier split; returns the two lists of file names."""
    files = sorted(p.name for p in dest.glob("*.obj"))
    if not 0 < heldout < len(files):
        raise RuntimeError(f"--heldout must be between 1 and {len(files) - 1}, got {heldout}")
    chosen = set(random.Random(seed).sample(files, heldout))
    lists = {"train": [f for f in files if f not in chosen], "heldout": [f for f in files if f in chosen]}
    shutil.rmtree(dest / "split", ignore_errors=True)
    for part, names in lists.items():
        (dest / "split" / part).mkdir(parents=True)
        for name in names:
            shutil.copyfile(dest / name, dest / "split" / part / name)
    return lists


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--sdist", type=Path, help=f"a local pybullet-{VERSION}.tar.gz instead of downloading it")
    source.add_argument("--wheel", type=Path, help=f"a local pybullet-{VERSION} wheel (.whl) instead of the sdist")
    parser.add_argument("--dest", type=Path, default=None, help="output folder (default: in the package cache)")
    parser.add_argument("--heldout", type=int, default=HELDOUT,
                        help=f"meshes copied to split/heldout/, the rest to split/train/ (default {HELDOUT})")
    args = parser.parse_args(argv)
    dest = args.dest or default_dest()
    try:
        given = args.sdist or args.wheel
        if given is not None and not given.is_file():
            raise RuntimeError(f"{given}: no such file")
        if args.wheel is not None and not re.match(rf"pybullet-{re.escape(VERSION)}-.*\.whl$", args.wheel.name):
            raise RuntimeError(f"{args.wheel}: not a pybullet-{VERSION} wheel (pybullet-{VERSION}-*.whl)")
        with tempfile.TemporaryDirectory() as tmp:
            archive = given or download_sdist(Path(tmp))
            digest = sha256(archive)
            if args.wheel is None and digest != SDIST_SHA256:
                raise RuntimeError(f"{archive}: SHA-256 {digest} is not that of pybullet-{VERSION}.tar.gz on PyPI")
            count = extract(archive, dest)
        if count != EXPECTED:
            raise RuntimeError(f"{archive}: found {count} meshes of random_urdfs/{FIRST}-{LAST}, expected {EXPECTED}")
        lists = split(dest, args.heldout)
        kind = "PyPI sdist, SHA-256 checked" if args.wheel is None else "wheel, SHA-256 recorded, not checked"
        (dest / "SOURCE.json").write_text(json.dumps({
            "source": f"{archive.name} ({kind}), pybullet_data/random_urdfs/{FIRST}-{LAST}",
            "sha256": digest, "scale": SCALE, "count": count,
            "split": {"seed": SPLIT_SEED, **lists},
            "note": "000-499 are held out for tests and are not extracted; load with --scale 0.015"}, indent=1) + "\n")
    except (RuntimeError, OSError, tarfile.TarError, zipfile.BadZipFile) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{count} meshes (scale {SCALE}) in {dest}; {len(lists['train'])} in {dest / 'split' / 'train'}, "
          f"{len(lists['heldout'])} in {dest / 'split' / 'heldout'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
