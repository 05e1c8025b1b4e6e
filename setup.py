"""Build settings that pyproject.toml cannot state: the package list with the Panda MJCF of the top-level
assets/panda_mjcf/ folder mapped into the package, so that a wheel ships it as gatac_jax/assets/panda_mjcf/
(`sim/scene.py` looks there first, then in the repository for an editable install). Everything else is in
pyproject.toml."""

from setuptools import find_packages, setup

ASSETS = "gatac_jax.assets.panda_mjcf"

setup(
    packages=find_packages("src") + [ASSETS],
    package_dir={"": "src", ASSETS: "assets/panda_mjcf"},
    package_data={ASSETS: ["*.xml", "*.md"]},
)
