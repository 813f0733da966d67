"""The device kit (observers/cuda/kit.py) on the host build: it imports nothing the GPU host
lacks, its stages 0, 1 and 3 pass, a stage past its limit is cut off and said, stale
references are reported, and what it carries stays under the 64 MiB a device run takes."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from appliance.bench.device_kit import prepare
from observers.cuda import binding, kit
from tests.cuda_host import host_library

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def kit_dir(tmp_path_factory):
    """The kit `make device-kit` prepared, where it is current (CI makes it first); else one
    prepared here."""
    host_library()
    manifest = kit.KIT_DIR / "manifest.json"
    if manifest.exists() and json.loads(manifest.read_text())["source_digest"] == \
            kit.source_digest():
        return kit.KIT_DIR
    d = tmp_path_factory.mktemp("kit")
    prepare(d)
    return d


def run_kit(args, kit_dir, out, strict=True, timeout=300):
    env = dict(os.environ, BOOMSTATE_KIT_STRICT="1" if strict else "0")
    return subprocess.run([sys.executable, "-m", "observers.cuda.kit", "--kit-dir", str(kit_dir),
                           "--out", str(out), *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)


def lines(out):
    return [json.loads(s) for s in (out / "kit.jsonl").read_text().splitlines()]


def test_stages_0_1_3_pass_on_the_host_build_with_only_the_devices_packages(kit_dir, tmp_path):
    r = run_kit(["--library", "host", "--stages", "0,1,3"], kit_dir, tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    got = lines(tmp_path)
    stages = [g for g in got if g["part"] == "stage"]
    assert [g["stage"] for g in stages] == [0, 1, 3] and all(g["ok"] for g in stages)
    parts = {(g["stage"], g["part"]): g for g in got}
    assert parts[(0, "references")]["ok"]
    for case in ("block_1024", "graph_2500_short_last_team", "collapse_block_1500",
                 "collapse_graph_1500", "fleet_of_3_is_3_singles", "200_live_calls_are_one_batch"):
        assert parts[(1, case)]["ok"], case
    assert parts[(1, "collapse_block_1500")]["recoveries"] > 0  # the weights did collapse
    whole = parts[(3, "long_1024")]  # the host build against the numba filter, 40 s of data
    assert whole["steps"] == 40001 and whole["flags_equal"] and whole["counts_equal"]
    assert whole["max_diff_over_sigma"] <= kit.PARITY_SIGMA and whole["resamples"] > 1000
    assert parts[(3, "long_graph_16384")]["ok"]
    assert parts[(-1, "kit")]["ok"]


def test_the_strict_kit_refuses_what_the_gpu_host_lacks():
    code = ("import sys; from observers.cuda.kit import _OnlyTheDevicesPackages as G; "
            "sys.meta_path.insert(0, G()); import observers.cuda.binding, ctypes, json\n"
            "for m in ('numba', 'appliance.recording', 'observers.pf'):\n"
            "    try:\n        __import__(m)\n    except ImportError as e:\n"
            "        print('refused', m)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split("\n")[:3] == ["refused numba", "refused appliance.recording",
                                       "refused observers.pf"]


def test_a_stage_past_its_limit_is_cut_off_and_the_lines_before_it_kept(kit_dir, tmp_path,
                                                                       monkeypatch):
    monkeypatch.setitem(kit.STAGES, 3, ("parity with the numba filter", 2))
    ns = type("A", (), {"stages": [0, 3], "out": tmp_path, "library": "host",
                        "kit_dir": kit_dir})()
    assert not kit.run_stages(ns)
    got = lines(tmp_path)
    stage3 = [g for g in got if g["part"] == "stage" and g["stage"] == 3][0]
    assert not stage3["ok"] and "timed out after 2 s" in stage3["error"]
    assert any(g["stage"] == 0 and g["part"] == "first_launch" and g["ok"] for g in got)
    assert got[-1]["part"] == "kit" and not got[-1]["ok"]


def test_stale_references_are_said(kit_dir, tmp_path):
    stale = tmp_path / "kit"
    stale.mkdir()
    (stale / "kit.npz").symlink_to(kit_dir / "kit.npz")
    m = json.loads((kit_dir / "manifest.json").read_text())
    (stale / "manifest.json").write_text(json.dumps({**m, "source_digest": "0" * 16}))
    r = run_kit(["--library", "host", "--stage", "0"], stale, tmp_path / "out")
    assert r.returncode == 0
    refs = [g for g in lines(tmp_path / "out") if g["part"] == "references"][0]
    assert not refs["ok"] and refs["digest"] == kit.source_digest()


def test_what_the_kit_carries_is_under_64_mib(kit_dir):
    carried = [*kit_dir.iterdir(), binding.HOST_LIBRARY]
    if binding.CUDA_LIBRARY.exists():
        carried.append(binding.CUDA_LIBRARY)
    assert sum(f.stat().st_size for f in carried) < 64 * 2**20


def test_the_device_stages_run_their_rows_at_small_sizes_on_the_host_build(kit_dir, tmp_path,
                                                                           monkeypatch):
    """Stage 4's rows, fleets and live calls (a fleet's per-sample call included) and stage 2's
    cut, on the host build at sizes it runs in seconds: the code a GPU host runs first time."""
    from observers.cuda import kit_device

    monkeypatch.setattr(kit_device, "ROWS", ((256, "block", 0), (300, "graph", 100)))
    monkeypatch.setattr(kit_device, "FLEETS", ((3, 100),))
    monkeypatch.setattr(kit_device, "LIVE", ((256, 40),))
    monkeypatch.setattr(kit_device, "LIVE_FLEET", (4, 30))
    k = kit.Kit(kit.library_path("host"), kit_dir)
    k.k = 1000
    k.data.update({n: k.data[n][:1000] for n in ("u_hold", "u_now", "z", "finite", "dt")})
    emit = kit.Lines(tmp_path)
    assert kit_device.stage_timings(k, emit)
    kit_device.cut(k)
    assert kit_device.stage_sanitizer(k, emit, "host")  # skipped: not the CUDA library
    got = lines(tmp_path)
    assert [g["part"] for g in got] == ["row", "row", "fleet", "live", "live_fleet", "targets",
                                        "skipped"]
    assert got[0]["steps"] == 1000 and got[3]["calls"] == 40 and got[4]["filters"] == 4
    assert all(g["us_per_step"] > 0 for g in got[:3])


def test_without_a_usable_gpu_the_environment_stage_says_why_within_seconds(kit_dir, tmp_path):
    """Stage 0 on the CUDA library: on a GPU its first launch passes; without one (or without
    a driver, or the library) the stage fails and its lines say why: the library's own error
    string, not a bare device count of 0."""
    r = run_kit(["--stages", "0"], kit_dir, tmp_path, timeout=120)
    parts = {g["part"]: g for g in lines(tmp_path) if g["stage"] == 0}
    if parts["first_launch"]["ok"]:
        assert r.returncode == 0 and parts["library"]["devices"] > 0
        return
    assert r.returncode != 0 and not parts["stage"]["ok"]
    lib = parts["library"]
    assert (not lib["ok"] and lib["error"]) or (lib["devices"] == 0 and lib["why_none"])
    assert parts["stage"]["seconds"] < 60


def test_the_kit_builds_the_host_library_as_make_does_without_make(tmp_path):
    """Where the carried host build does not load (another glibc), stage 0 builds it with g++
    and the Makefile's own flags, no make needed: the library it builds speaks this API."""
    import ctypes

    from observers.cuda import kit_device

    host_flags, nvcc_flags = kit_device.makefile_flags()
    assert "-ffp-contract=off" in host_flags and "-shared" in nvcc_flags
    target = tmp_path / "libboomstate_pf_host.so"
    r = kit_device.build(["g++", *host_flags, "-o", str(target), "pf_host.cpp"], tmp_path,
                         "host_build.txt")
    assert r["ok"], r["tail"]
    lib = ctypes.CDLL(str(target))
    assert lib.bs_pf_api_version() == binding.API_VERSION
    assert (tmp_path / "host_build.txt").read_text().startswith("g++ -std=c++20")
