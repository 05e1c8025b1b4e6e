"""The package's layers (docs/architecture.md): no module imports from a layer above its own, and the import graph
has no cycle at all (not even inside one layer).

Every module of src/gatac_jax is parsed (nothing is imported), and every import it makes counts, function-local
ones included: a local import hides a cycle from Python, not from these tests.
"""

import ast
from pathlib import Path


SRC = Path(__file__).resolve().parents[1] / "src"

# Bottom to top. A module may import from its own layer and the layers below it.
LAYERS = ("base", "sim", "config", "objects", "env", "expert", "learn", "training", "apps")
# Module-name prefixes of each layer; the longest matching prefix decides.
PREFIXES = {
    "gatac_jax": "base",  # the package's __init__ (its version)
    "gatac_jax.jax_setup": "base",  # process-wide JAX set-up, imported by sim/__init__ and env/__init__
    "gatac_jax.sim": "sim",
    "gatac_jax.config": "config",  # EnvConfig: imports sim's CameraConfig, shared by everything above
    "gatac_jax.objects": "objects",
    "gatac_jax.env": "env",
    "gatac_jax.expert": "expert",
    "gatac_jax.learn": "learn",
    "gatac_jax.training": "training",
    "gatac_jax.cli": "apps",
    "gatac_jax.train": "apps",
    "gatac_jax.evaluate": "apps",
    "gatac_jax.sweep": "apps",
    "gatac_jax.bench": "apps",
    "gatac_jax.render": "apps",
    "gatac_jax.expert.__main__": "apps",
}
# The entry points share cli.py but never import one another.
ENTRY_POINTS = {"gatac_jax.train", "gatac_jax.evaluate", "gatac_jax.bench", "gatac_jax.sweep",
                "gatac_jax.render", "gatac_jax.expert.__main__"}
# The learner sees observations and replay rows, not the simulator: of the layers below its own it may import
# only these modules (the hand-frame geometry, the gripper's points, the env's action limits) and the base.
LEARN_MAY_IMPORT = {"gatac_jax.sim.geometry", "gatac_jax.sim.gripper", "gatac_jax.config"}


def module_name(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted((SRC / "gatac_jax").rglob("*.py"))}


def layer_of(name: str) -> str:
    best = max((p for p in PREFIXES if name == p or name.startswith(p + ".")), key=len, default=None)
    if best is None:
        raise KeyError(name)
    return PREFIXES[best]


def imports_of(name: str) -> list[tuple[str, int]]:
    """(imported gatac_jax module, line) for every import statement of module `name`, local ones included."""
    path = MODULES[name]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package, one level up per extra dot
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.append((sub if sub in MODULES else base, node.lineno))
    return [(target, line) for target, line in dict.fromkeys(found)  # `from m import a, b`: once
            if target == "gatac_jax" or target.startswith("gatac_jax.")]


def violations() -> list[str]:
    rank = {layer: i for i, layer in enumerate(LAYERS)}
    out = []
    for name in MODULES:
        own = layer_of(name)
        for target, line in imports_of(name):
            theirs = layer_of(target)
            where = f"{name} ({own}) imports {target} ({theirs}), line {line}"
            if rank[theirs] > rank[own]:
                out.append(f"{where}: a layer above its own")
            elif name in ENTRY_POINTS and target in ENTRY_POINTS and target != name:
                out.append(f"{where}: one entry point importing another")
            elif own == "learn" and rank["base"] < rank[theirs] < rank["learn"] and target not in LEARN_MAY_IMPORT:
                out.append(f"{where}: the learner imports below it only {sorted(LEARN_MAY_IMPORT)}")
    return out


def test_every_module_has_a_layer():
    unplaced = []
    for name in MODULES:
        try:
            layer_of(name)
        except KeyError:
            unplaced.append(name)
    assert not unplaced, f"modules in no layer (add them to PREFIXES): {unplaced}"


def targets(name: str) -> set[str]:
    return {target for target, _ in imports_of(name)}


def test_the_parser_sees_every_kind_of_import():
    # `from package import module` names the module; imports inside functions count (training/evaluation imports
    # the trainer only there); a package's __init__ counts as a module.
    assert {"gatac_jax.sim.camera", "gatac_jax.sim.control"} <= targets("gatac_jax.env.grasp")
    assert "gatac_jax.training.trainer" in targets("gatac_jax.training.evaluation")
    assert "gatac_jax.jax_setup" in targets("gatac_jax.sim")


def test_a_local_back_edge_is_found(tmp_path, monkeypatch):
    fake = tmp_path / "fake.py"
    fake.write_text("def f():\n    from gatac_jax.expert import policy\n    from . import geometry\n")
    monkeypatch.setitem(MODULES, "gatac_jax.sim.fake", fake)
    assert targets("gatac_jax.sim.fake") == {"gatac_jax.expert.policy", "gatac_jax.sim.geometry"}
    assert [v for v in violations() if v.startswith("gatac_jax.sim.fake ")] == [
        "gatac_jax.sim.fake (sim) imports gatac_jax.expert.policy (expert), line 2: a layer above its own"]


def test_no_module_imports_from_a_layer_above_its_own():
    found = violations()
    assert not found, "layer violations:\n" + "\n".join(found)


def cycles() -> list[list[str]]:
    """One cycle of the module import graph (`imports_of`, local imports included) per back edge that a depth-first
    search finds, each as [a, b, ..., a]; [] when the graph is acyclic. An import of a package counts as an edge
    to its `__init__`."""
    graph = {name: sorted({t for t, _ in imports_of(name) if t in MODULES and t != name}) for name in MODULES}
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []
    found = []

    def visit(name: str) -> None:
        state[name] = 1
        path.append(name)
        for target in graph[name]:
            if state.get(target) == 1:
                found.append(path[path.index(target):] + [target])
            elif target not in state:
                visit(target)
        path.pop()
        state[name] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name)
    return found


def test_a_cycle_is_found(tmp_path, monkeypatch):
    # Two modules of one layer that import each other, one of them only inside a function.
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("from gatac_jax.sim import fake_b\n")
    b.write_text("def f():\n    from gatac_jax.sim import fake_a\n")
    monkeypatch.setitem(MODULES, "gatac_jax.sim.fake_a", a)
    monkeypatch.setitem(MODULES, "gatac_jax.sim.fake_b", b)
    assert not [v for v in violations() if "fake_" in v]  # one layer: no layer violation
    assert ["gatac_jax.sim.fake_a", "gatac_jax.sim.fake_b", "gatac_jax.sim.fake_a"] in cycles()


def test_the_import_graph_has_no_cycle():
    found = cycles()
    assert not found, "import cycles:\n" + "\n".join(" -> ".join(c) for c in found)
