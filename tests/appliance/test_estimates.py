import csv

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from appliance.core.channels import ESTIMATE_DTYPE
from appliance.recording.estimates import ESTIMATE_SCHEMA, write_table_csv


def read_back(path):
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    return rows


def test_csv_table_is_exact_with_nan_as_empty(tmp_path):
    rng = np.random.default_rng(0)
    t = np.zeros(500, dtype=ESTIMATE_DTYPE)
    for n in ESTIMATE_DTYPE.names:
        if t.dtype[n].kind == "f":
            t[n] = rng.normal(size=500) * 10.0 ** rng.integers(-300, 300, 500)
        else:
            t[n] = rng.integers(-(2**63), 2**63 - 1, 500)
    t["innov_s1"][::3] = np.nan
    t["nis"][7] = -0.0
    f = tmp_path / "t.csv"
    write_table_csv(f, t)
    rows = read_back(f)
    assert len(rows) == 500
    for n in ESTIMATE_DTYPE.names:
        if t.dtype[n].kind == "f":
            back = np.array([float(r[n]) if r[n] != "" else np.nan for r in rows])
            assert np.array_equal(back, t[n], equal_nan=True), n
        else:
            assert [int(r[n]) for r in rows] == t[n].tolist(), n
    assert rows[1]["innov_s1"] != "" and rows[0]["innov_s1"] == ""
    assert str(np.copysign(1, float(rows[7]["nis"]))) == "-1.0"


@settings(max_examples=50, deadline=None)
@given(values=st.lists(st.floats(allow_nan=True, allow_infinity=False), min_size=1,
                       max_size=40))
def test_csv_table_round_trips_any_float(tmp_path_factory, values):
    t = np.zeros(len(values), dtype=[("t_ns", np.int64), ("v", np.float64)])
    t["t_ns"] = np.arange(len(values))
    t["v"] = values
    f = tmp_path_factory.mktemp("csv") / "v.csv"
    write_table_csv(f, t)
    back = np.array([float(r["v"]) if r["v"] != "" else np.nan for r in read_back(f)])
    assert np.array_equal(back, t["v"], equal_nan=True)


def test_empty_table_has_a_header(tmp_path):
    f = tmp_path / "e.csv"
    write_table_csv(f, np.zeros(0, dtype=ESTIMATE_DTYPE))
    assert f.read_text().strip().split(",")[0] == "t_ns"


def test_estimate_schema_names_every_column():
    from observers.augment import NAMES
    unknowns = {f"{pre}{n}" for n in NAMES for pre in ("", "sigma_")}
    assert set(ESTIMATE_SCHEMA["properties"]) == set(ESTIMATE_DTYPE.names) | unknowns
    assert set(ESTIMATE_SCHEMA["required"]) == set(ESTIMATE_DTYPE.names)
    assert ESTIMATE_SCHEMA["properties"]["sigma_payload_kg"]["description"] == "[kg]"
    assert ESTIMATE_SCHEMA["properties"]["sigma_theta1"]["description"] == "[rad]"
    assert ESTIMATE_SCHEMA["properties"]["force1_n"]["description"] == "[N]"


def test_run_csv_equals_the_table_csv_across_pieces(tmp_path, monkeypatch):
    """The estimate writer prints a run a piece of rows at a time straight from its arrays:
    the same bytes as the table of that run, wherever the pieces are cut; the augmented
    unknowns the run estimated (here the payload and gyro1's bias) follow as columns."""
    from appliance.recording import csv_splice
    from appliance.recording.estimates import estimate_table, write_run_csv
    from observers.protocol import Run

    rng = np.random.default_rng(1)
    n = 1001
    aug = np.full((n, 2, 5), np.nan)
    aug[:, :, 2] = rng.normal(100.0, 5.0, (n, 2)) ** 2 / 100
    aug[:, :, 3] = rng.random((n, 2)) * 1e-6
    P = np.einsum("ki,ij->kij", rng.random((n, 4)), np.eye(4))
    run = Run(x=rng.normal(size=(n, 4)), P=P, nis=rng.random(n),
              flags=rng.integers(0, 64, n).astype(np.uint8),
              derived=rng.normal(size=(n, 8)) * 1e4,
              innovation=np.where(rng.random((n, 4)) < 0.5, np.nan, 1e-3), augmented=aug)
    t_ns = np.arange(n, dtype=np.int64) * 1_000_000
    whole = tmp_path / "whole.csv"
    write_table_csv(whole, estimate_table(t_ns, run))
    for rows in (1, 7, 1000, 4096):
        monkeypatch.setattr(csv_splice, "PIECE_ROWS", rows)
        f = tmp_path / f"run{rows}.csv"
        write_run_csv(f, t_ns, run)
        assert f.read_bytes() == whole.read_bytes(), rows
    back = read_back(whole)
    assert len(back) == n
    assert {"payload_kg", "sigma_payload_kg", "bias_gyro1"} <= set(back[0])
    assert "force_1" not in back[0]
    assert float(back[5]["payload_kg"]) == aug[5, 0, 2]


def test_the_csv_written_beside_the_estimate_is_the_whole_runs(tmp_path, monkeypatch):
    """`estimate --out X.csv` writes each part of the run while the next is estimated: the
    same bytes as the whole run written after it, wherever the parts are cut (the UKF and
    the particle filter keep their state between parts); a write that fails names the file,
    stops the run and leaves neither the file nor its part behind."""
    from appliance import offline
    from appliance.core.errors import RecordingError
    from appliance.core.progress import Progress
    from appliance.recording import estimates
    from appliance.recording.estimates import write_run_csv
    from appliance.recording.files import load
    from appliance.recording.reference import reference_recording
    from observers.estimate import concat_runs, estimate
    from observers.factory import make_observer

    rec = load(reference_recording())
    sensors = rec.sensors[:3001]
    mask = np.array([False, True, True, False])  # gyro1,s2
    def observer(kind):
        return make_observer("ukf") if kind == "ukf" else make_observer("pf", particles=128,
                                                                         seed=3)

    for kind in ("ukf", "pf"):
        whole = tmp_path / f"whole-{kind}.csv"
        write_run_csv(whole, sensors["t_ns"], estimate(observer(kind), sensors, mask))
        for steps in (7, 700, 5000):
            monkeypatch.setattr(offline, "OVERLAP_STEPS", steps)
            f = tmp_path / f"parts-{kind}-{steps}.csv"
            parts, _ = offline.estimate_writing_csv(observer(kind), sensors, mask, f,
                                                    Progress("e", 1))
            assert [p.x.shape[0] for p in parts][:1] == [min(steps, 3001)]
            assert concat_runs(parts).x.shape[0] == 3001
            assert f.read_bytes() == whole.read_bytes(), (kind, steps)
        monkeypatch.setattr(offline, "_write_beside", True)
        offline.set_write_beside(False)  # a fleet's worker: the whole run, then its CSV
        f = tmp_path / f"after-{kind}.csv"
        parts, _ = offline.estimate_writing_csv(observer(kind), sensors, mask, f,
                                                Progress("e", 1))
        offline.set_write_beside(True)
        assert [p.x.shape[0] for p in parts] == [3001]
        assert f.read_bytes() == whole.read_bytes(), kind
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []

    def full(fh, ints, floats):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(estimates, "write_lines", full)
    monkeypatch.setattr(offline, "OVERLAP_STEPS", 500)
    bad = tmp_path / "full.csv"
    with pytest.raises(RecordingError, match="full.csv: cannot write: No space left"):
        offline.estimate_writing_csv(make_observer("ukf"), sensors, mask, bad, Progress("e", 1))
    assert not bad.exists() and not (tmp_path / ".full.csv.part").exists()
