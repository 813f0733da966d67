"""The import rules of the architecture (DESIGN.md), checked on the source."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the twin simulates the crane, so it shares the crane model (parameters, geometry, rigid
#: body): one copy of the machine's physics. No other driver may import observers.
TWIN_MODULES = {"twin.py", "twin_plant.py"}
MODEL_MODULES = {"observers.params", "observers.kernels.layout", "observers.kernels.jit",
                 "observers.kernels.geometry", "observers.kernels.model"}


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            for a in node.names:  # `from pkg import module` names the module itself
                sub = f"{node.module}.{a.name}"
                is_module = (ROOT / (sub.replace(".", "/") + ".py")).exists()
                out.add(sub if is_module else node.module)
    return out


def top(name: str) -> str:
    return name.split(".")[0]


def test_drivers_import_no_observer_except_the_twin_model():
    for f in (ROOT / "drivers").rglob("*.py"):
        for name in imports(f):
            assert top(name) != "tui", f
            if top(name) == "observers":
                assert f.name in TWIN_MODULES and name in MODEL_MODULES, (f, name)


def test_observers_import_no_driver_or_tui():
    for f in (ROOT / "observers").rglob("*.py"):
        assert not {top(n) for n in imports(f)} & {"drivers", "tui"}, f


def test_tui_imports_no_core_package():
    for f in (ROOT / "tui").rglob("*.py"):
        assert not {top(n) for n in imports(f)} & {"drivers", "observers"}, f
