"""Modules shared by the tests, imported as `from helpers import NAME`: pytest puts `tests/` on `sys.path`, where
`tests/conftest.py` sits. `oracle`: scripted grasps with a known hand pose."""
