"""A non-editable install works: the wheel ships the Panda MJCF, and an env built from it steps.

The wheel is built from a copy of the tree without build isolation and installed without an index, so the test
needs no network, only setuptools (the `test` extra installs it). The fresh virtual environment sees this one's
site-packages for the dependencies (a .pth file of plain paths: no other .pth file there runs, so an editable
install of this repository stays invisible), and neither the repository nor PYTHONPATH is on its path.
"""

import importlib.util
import os
import shutil
import site
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

STEP_ONCE = """
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

import gatac_jax
from gatac_jax.config import EnvConfig
from gatac_jax.env.grasp import GraspEnv
from gatac_jax.jax_setup import enable_compilation_cache
from gatac_jax.sim import object_spec, scene

package = Path(gatac_jax.__file__).parent
assert package.is_relative_to(sys.prefix), f"imported {package}, not the wheel installed in {sys.prefix}"
assert scene.ASSET_DIR == package / "assets" / "panda_mjcf", scene.ASSET_DIR
enable_compilation_cache()
env = GraspEnv(object_spec.TEST_BOX, EnvConfig(horizon=2, camera=None, reset_candidates=1))
state = jax.jit(lambda key: env.step(env.reset(key), jnp.zeros(6)))(jax.random.PRNGKey(0))  # one program
assert int(state.info["step"]) == 1 and bool(jnp.all(jnp.isfinite(state.data.qpos)))
print("stepped", scene.ASSET_DIR)
"""


def run(cmd, env, cwd):
    out = subprocess.run([str(c) for c in cmd], env=env, cwd=cwd, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, f"{cmd} failed:\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    return out.stdout


@pytest.mark.wheel
@pytest.mark.skipif(importlib.util.find_spec("setuptools") is None,
                    reason="building the wheel offline needs setuptools: pip install -e '.[test]'")
def test_wheel_ships_the_mjcf_and_its_env_steps(tmp_path):
    tree = tmp_path / "tree"  # a copy: the build writes build/ and *.egg-info next to the sources
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info")
    for name in ("src", "assets"):
        shutil.copytree(ROOT / name, tree / name, ignore=ignore)
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy(ROOT / name, tree / name)
    env = dict(os.environ, PIP_NO_INPUT="1", PIP_DISABLE_PIP_VERSION_CHECK="1", JAX_PLATFORMS="cpu")
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w",
         tmp_path / "dist", tree], env, tmp_path)
    (wheel,) = (tmp_path / "dist").glob("gatac_jax-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for asset in ("scene.xml", "panda.xml"):
        assert f"gatac_jax/assets/panda_mjcf/{asset}" in names

    venv.create(tmp_path / "venv", with_pip=False)
    python = tmp_path / "venv" / "bin" / "python"
    purelib = run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], env, tmp_path).strip()
    paths = site.getsitepackages() + [site.getusersitepackages()]
    Path(purelib, "dependencies.pth").write_text("".join(f"{p}\n" for p in paths if Path(p).is_dir()))
    env.pop("PYTHONPATH", None)  # the tests' `src` must not shadow the installed package
    # --ignore-installed: this environment's own gatac-jax (seen through the .pth) is left alone, not uninstalled.
    run([python, "-m", "pip", "install", "--no-deps", "--no-index", "--ignore-installed", wheel], env, tmp_path)
    assert "stepped" in run([python, "-c", STEP_ONCE], env, tmp_path)
