"""Facts about the house a newcomer can check from the imports (docs/architecture.md).

Floors, bottom up: the base modules (suite, files, signal, presets) < sim, data, models <
policies < train, runtime < collect, eval, serving, robots < cli, demo, reproduce. No module imports from a higher floor (a lazy
import inside a function counts too); models import only models; the runtime imports no torch,
no simulator, no policy; the simulator never imports policies, models or training; the registry
imports only config dataclasses; there is no import cycle; no source file is over 500 lines;
exactly one function runs a chunk policy (the runtime's `run_chunk`, which its inference worker
and the policy server call); the policy server imports no torch, no simulator, no policy.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "fawam"
FLOOR = {"sim": 1, "data": 1, "models": 1, "policies": 2, "train": 3, "runtime": 3, "collect": 4, "eval": 4,
         "serving": 4, "robots": 4, "cli": 5, "demo": 5, "reproduce": 5}
ENTRY_POINTS = ("fawam", "fawam.__main__")   # `import fawam` registers the Gymnasium ids; `python -m fawam`


def _module(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _trees() -> dict[str, ast.Module]:
    return {_module(p): ast.parse(p.read_text(), str(p)) for p in sorted(SRC.rglob("*.py"))}


def _imports(name: str, tree: ast.Module) -> dict[str, set[str]]:
    """module imported -> names taken from it, for every import statement of the module."""
    is_pkg = (SRC.parent / name.replace(".", "/") / "__init__.py").exists()
    pkg = name if is_pkg else name.rpartition(".")[0]
    out: dict[str, set[str]] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                out.setdefault(a.name, set())
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            out.setdefault(base, set()).update(a.name for a in node.names)
    return out


def _floor(module: str) -> int:
    return FLOOR.get(module.split(".")[1], 0) if "." in module else 0


def _project_graph() -> dict[str, set[str]]:
    trees = _trees()
    graph = {}
    for m, t in trees.items():
        deps = set()
        for mod, names in _imports(m, t).items():
            deps |= {f"{mod}.{n}" for n in names if f"{mod}.{n}" in trees}   # `from pkg import module`
            if mod in trees:
                deps.add(mod)
        graph[m] = deps - {m}
    return graph


def test_no_module_imports_from_a_higher_floor():
    bad = [f"{m} (floor {_floor(m)}) imports {d} (floor {_floor(d)})"
           for m, deps in _project_graph().items() if m not in ENTRY_POINTS and m != "fawam.presets"
           for d in deps if _floor(d) > _floor(m)]
    assert not bad, "\n".join(bad)


def test_the_registry_imports_only_config_dataclasses():
    imports = _imports("fawam.presets", _trees()["fawam.presets"])
    project = {mod: names for mod, names in imports.items() if mod.startswith("fawam")}
    bad = {f"{mod}.{n}" for mod, names in project.items() for n in names if not n.endswith("Config")}
    assert not bad and not any(mod.startswith("fawam.train") for mod in project), sorted(bad)


def test_models_import_only_models_the_runtime_no_torch_the_simulator_no_policies():
    for m, tree in _trees().items():
        deps = set(_imports(m, tree))
        if m.startswith("fawam.models"):
            assert not {d for d in deps if d.startswith("fawam") and not d.startswith("fawam.models")}, m
        if m.startswith("fawam.runtime"):
            assert not {d for d in deps if d.split(".")[0] in ("torch", "mujoco")}, m
            assert not {d for d in deps if d.startswith(("fawam.sim", "fawam.policies", "fawam.models"))}, m
        if m == "fawam.serving.server":        # it serves whatever policy it is given
            assert not {d for d in deps if d.split(".")[0] in ("torch", "mujoco")
                        or d.startswith(("fawam.sim", "fawam.policies", "fawam.models"))}, m
        if m.startswith("fawam.sim"):
            assert not {d for d in deps if d.startswith(("fawam.policies", "fawam.models", "fawam.train",
                                                         "fawam.runtime"))}, m


def test_there_is_no_import_cycle():
    graph = _project_graph()
    state: dict[str, int] = {}

    def visit(m, path):
        state[m] = 1
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                raise AssertionError("import cycle: " + " -> ".join(path[path.index(d):] + [d]))
            if d not in state:
                visit(d, path + [d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state and m not in ENTRY_POINTS:
            visit(m, [m])


def test_no_source_file_is_over_500_lines():
    long = {str(p.relative_to(SRC)): n for p in SRC.rglob("*.py") if (n := len(p.read_text().splitlines())) > 500}
    assert not long, long


def test_exactly_one_function_runs_a_chunk_policy():
    """Calls of `.predict_chunk(` outside a policy's own `predict_chunk` (a wrapper that delegates
    is a policy, not a loop): only the runtime's `run_chunk`."""
    callers = []
    for m, tree in _trees().items():
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)) and fn.name != "predict_chunk":
                calls = [c for c in ast.walk(fn) if isinstance(c, ast.Call) and isinstance(c.func, ast.Attribute)
                         and c.func.attr == "predict_chunk"]
                if calls:
                    callers.append(f"{m}.{fn.name}")
    assert len(callers) == 1 and callers[0].startswith("fawam.runtime."), callers
