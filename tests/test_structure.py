"""The shape of the code a newcomer relies on: modules of a few hundred lines, functions that fit
on a screen (numba kernels that do not say why), every kernel module under the shared
decorator and in the cache's digest, and typed configuration sections that match the option
table."""

import ast
import dataclasses
import re
from pathlib import Path

from appliance import config
from appliance.core import jit

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("appliance", "drivers", "observers", "tui")
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 80
DECORATORS = {"kernel", "inline_kernel", "standalone_kernel", "parallel_kernel"}


def sources() -> list[Path]:
    out = [f for p in PACKAGES for f in sorted((ROOT / p).rglob("*.py"))]
    assert len(out) > 50  # the walk sees the tree
    return out


def decorators(node: ast.FunctionDef) -> set[str]:
    return {ast.unparse(d).split("(")[0].split(".")[-1] for d in node.decorator_list}


def test_no_module_is_over_400_lines():
    long = {str(f.relative_to(ROOT)): n for f in sources()
            if (n := f.read_text().count("\n")) > MAX_MODULE_LINES}
    assert not long


def test_no_function_is_over_80_lines_unless_a_kernel_says_why():
    long = []
    for f in sources():
        text = f.read_text()
        lines = text.splitlines()
        for node in ast.walk(ast.parse(text)):
            if not isinstance(node, ast.FunctionDef):
                continue
            if node.end_lineno - node.lineno + 1 <= MAX_FUNCTION_LINES:
                continue
            # a kernel may be longer where a comment just above it says why
            above = "\n".join(lines[max(node.lineno - 9, 0):node.lineno - 1])
            if decorators(node) & DECORATORS and re.search(r"#.*\blong\b", above):
                continue
            long.append(f"{f.relative_to(ROOT)}:{node.lineno} {node.name}")
    assert not long


def test_every_numba_module_uses_the_shared_decorator_and_is_in_the_cache_digest():
    users, raw = set(), []
    for f in sources():
        text = f.read_text()
        rel = str(f.relative_to(ROOT))
        if re.search(r"^@(numba\.)?(njit|jit)\b", text, re.M):
            raw.append(rel)
        if any(re.search(rf"^@{d}\b", text, re.M) for d in DECORATORS):
            users.add(rel)
    assert not raw, "numba decorators outside appliance.core.jit"
    # the layout defines no kernel, but its indices are frozen into every kernel's binary
    assert users == set(jit.KERNEL_MODULES) - {"observers/model/layout.py"}
    assert all((ROOT / m).exists() for m in jit.KERNEL_MODULES)


def test_the_typed_sections_hold_exactly_the_options_of_their_section():
    assert set(config.SECTION_TYPES) == set(config.SECTIONS)
    for section, typ in config.SECTION_TYPES.items():
        keys = [o[1] for o in config.OPTIONS if o[0] == section]
        assert [f.name for f in dataclasses.fields(typ)] == keys, section


def test_a_typed_section_reads_what_the_file_and_the_flags_set(tmp_path):
    f = tmp_path / "a.toml"
    f.write_text('[observer]\nkind = "pf"\nparticles = 512\n[loop]\nreorder_ms = 2\n')
    cfg = config.load_config(f, {"record.dir": "/tmp/x", "input.udp_allow": ["127.0.0.1"]})
    assert cfg.observer.kind == "pf" and cfg.observer.particles == 512
    assert cfg.loop.reorder_ms == 2.0 and isinstance(cfg.loop.reorder_ms, float)
    assert cfg.record.dir == "/tmp/x" and cfg.input.udp_allow == ("127.0.0.1",)
    assert cfg.observer.sensors == "all"  # the default
    back = config.config_from_metadata(cfg.as_metadata(), "meta", ("record",))
    assert back.observer == cfg.observer and back.loop == cfg.loop
    assert back.record.dir == ""  # dropped: the default again
