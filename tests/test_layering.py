"""The import rules of the architecture (DESIGN.md, each package's ``__init__``), checked on the
source: who may import whom."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("appliance", "drivers", "observers", "tui")
#: the shared vocabulary: the one part of ``appliance`` that drivers, observers and tui import
CORE = "appliance.core"
#: the crane model: the one part of ``observers`` the twin imports
MODEL = "observers.model"


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> set[str]:
    """Every project module ``path`` imports (``from pkg import module`` names the module)."""
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                base = ROOT / sub.replace(".", "/")
                is_module = base.with_suffix(".py").exists() or (base / "__init__.py").exists()
                out.add(sub if is_module else node.module)
    return {n for n in out if n.split(".")[0] in PACKAGES}


def sources(package: str) -> list[Path]:
    return sorted((ROOT / package.replace(".", "/")).rglob("*.py"))


def within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def test_the_rules_see_every_package():
    # a rule over no files holds vacuously: each package and the two leaves exist and import
    for package in PACKAGES + (CORE, MODEL):
        assert sources(package), package
    assert any(imports(f) for f in sources("drivers"))


@pytest.mark.parametrize("package", ["drivers", "observers", "tui"])
def test_of_the_appliance_only_its_core_is_imported(package):
    for f in sources(package):
        for name in imports(f):
            if within(name, "appliance"):
                assert within(name, CORE) or name == "appliance", (module_name(f), name)


def test_the_core_is_a_leaf():
    for f in sources(CORE):
        for name in imports(f):
            assert within(name, CORE), (module_name(f), name)


def test_the_model_builds_on_the_core_alone():
    for f in sources(MODEL):
        for name in imports(f):
            assert within(name, CORE) or within(name, MODEL), (module_name(f), name)


def test_observers_import_no_driver_or_tui():
    for f in sources("observers"):
        for name in imports(f):
            assert not (within(name, "drivers") or within(name, "tui")), (module_name(f), name)


def test_of_the_observers_the_twin_shares_only_the_model():
    for f in sources("drivers"):
        for name in imports(f):
            assert not within(name, "tui"), (module_name(f), name)
            if within(name, "observers"):
                assert within(module_name(f), "drivers.twin") and within(name, MODEL), (
                    module_name(f), name)


def test_the_tui_talks_only_the_control_protocol():
    for f in sources("tui"):
        for name in imports(f):
            assert within(name, "tui") or within(name, CORE), (module_name(f), name)


def test_recordings_do_not_reach_into_the_running_appliance():
    # a file format must be readable without the live appliance, replay, bench or the CLI
    above = ("appliance.live", "appliance.replay", "appliance.bench", "appliance.cli")
    for f in sources("appliance.recording"):
        for name in imports(f):
            assert not any(within(name, a) for a in above), (module_name(f), name)


def test_no_command_module_is_imported_outside_the_cli():
    for package in PACKAGES:
        for f in sources(package):
            if within(module_name(f), "appliance.cli"):
                continue
            for name in imports(f):
                assert not within(name, "appliance.cli"), (module_name(f), name)
