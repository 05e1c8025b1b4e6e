"""experiments/fetch_random_urdfs.py on small stand-in archives: only meshes 500-999 leave the archive (000-499
are held out), a wheel works like the sdist, and the train / held-out split is disjoint, complete and fixed."""

import importlib.util
import io
import json
import tarfile
import zipfile
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[1] / "experiments" / "fetch_random_urdfs.py"


@pytest.fixture(scope="module")
def fetch():
    spec = importlib.util.spec_from_file_location("fetch_random_urdfs", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


NUMBERS = ("000", "499", "500", "501", "777", "999")


def _wheel(path: Path) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        for n in NUMBERS:
            z.writestr(f"pybullet_data/random_urdfs/{n}/{n}.obj", f"o mesh {n}\n")
            z.writestr(f"pybullet_data/random_urdfs/{n}/{n}.urdf", "<robot/>\n")
    return path


def _sdist(path: Path) -> Path:
    with tarfile.open(path, "w:gz") as tar:
        for n in NUMBERS:
            data = f"o mesh {n}\n".encode()
            info = tarfile.TarInfo(f"pybullet-3.2.7/examples/pybullet/gym/pybullet_data/random_urdfs/{n}/{n}.obj")
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return path


@pytest.mark.parametrize("make", [_wheel, _sdist])
def test_only_500_to_999_are_extracted(fetch, tmp_path, make):
    archive = make(tmp_path / ("pybullet-3.2.7-cp311-none-any.whl" if make is _wheel else "pybullet-3.2.7.tar.gz"))
    dest = tmp_path / "out"
    assert fetch.extract(archive, dest) == 4
    assert sorted(p.name for p in dest.iterdir()) == ["500.obj", "501.obj", "777.obj", "999.obj"]
    assert (dest / "777.obj").read_text() == "o mesh 777\n"


def test_a_wheel_gives_the_meshes_and_a_fixed_split(fetch, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(fetch, "EXPECTED", 4)
    wheel = _wheel(tmp_path / "pybullet-3.2.7-cp311-cp311-manylinux_2_17_x86_64.whl")
    dest = tmp_path / "meshes"
    assert fetch.main(["--wheel", str(wheel), "--dest", str(dest), "--heldout", "1"]) == 0
    source = json.loads((dest / "SOURCE.json").read_text())
    train, heldout = source["split"]["train"], source["split"]["heldout"]
    assert len(heldout) == 1 and sorted(train + heldout) == ["500.obj", "501.obj", "777.obj", "999.obj"]
    assert sorted(p.name for p in (dest / "split" / "heldout").iterdir()) == heldout
    assert sorted(p.name for p in (dest / "split" / "train").iterdir()) == train
    assert source["sha256"] == fetch.sha256(wheel) and "not checked" in source["source"]
    assert fetch.split(dest, 1) == {"train": train, "heldout": heldout}  # the same draw again
    assert "3 in" in capsys.readouterr().out


def test_bad_archives_are_one_error_line(fetch, tmp_path, capsys):
    other = tmp_path / "numpy-2.0-cp311-none-any.whl"
    other.write_bytes(b"")
    assert fetch.main(["--wheel", str(other), "--dest", str(tmp_path / "x")]) == 2
    assert capsys.readouterr().err == f"error: {other}: not a pybullet-3.2.7 wheel (pybullet-3.2.7-*.whl)\n"
    wheel = _wheel(tmp_path / "pybullet-3.2.7-cp311-none-any.whl")
    assert fetch.main(["--wheel", str(wheel), "--dest", str(tmp_path / "y")]) == 2  # 4 meshes, not 500
    assert capsys.readouterr().err.startswith(f"error: {wheel}: found 4 meshes of random_urdfs/500-999")
    fake_sdist = _sdist(tmp_path / "pybullet-3.2.7.tar.gz")
    assert fetch.main(["--sdist", str(fake_sdist), "--dest", str(tmp_path / "z")]) == 2
    assert "is not that of pybullet-3.2.7.tar.gz on PyPI" in capsys.readouterr().err
