"""The observability analysis: its Gramian equals the exact one of a linear model, its rank the
numerical rank of the observability matrix, and on the crane it says what the sensor sets can
and cannot see."""

import numpy as np
import pytest

from observers.model.dynamics import LINEAR
from observers.observability import analyse, window_bound

NOISE = np.array([0.1, 0.2, 0.1, 0.2])


def linear_p(A, B, C):
    return np.concatenate([A.ravel(), B.ravel(), C.ravel()]).astype(np.float64)


def observability_matrix(A, C, mask, T):
    rows, Ak = [], np.eye(4)
    for _ in range(T):
        rows.append((C @ Ak)[mask] / NOISE[mask][:, None])
        Ak = A @ Ak
    return np.vstack(rows)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_gramian_of_a_linear_model_is_the_exact_one(seed):
    rng = np.random.default_rng(seed)
    A = np.eye(4) + 0.01 * rng.normal(size=(4, 4))
    B, C = 0.01 * rng.normal(size=(4, 4)), rng.normal(size=(4, 4))
    mask = np.array([True, False, True, False])
    T = 50
    u = rng.normal(size=(T, 4))
    b = window_bound(rng.normal(size=4), u, 1.0, linear_p(A, B, C), mask, NOISE, model=LINEAR)
    obs_m = observability_matrix(A, C, mask, T)
    np.testing.assert_allclose(b.information, obs_m.T @ obs_m, rtol=1e-6)
    assert b.rank() == np.linalg.matrix_rank(obs_m) == 4


def test_an_unobservable_linear_model_is_found_rank_deficient():
    A = np.diag([0.99, 0.98, 0.97, 0.96])  # decoupled: a state is seen only by its own output
    C = np.diag([1.0, 1.0, 0.0, 0.0])
    B = np.zeros((4, 4))
    B[0, 2] = 0.1  # input 2 drives state 0 (seen), input 3 drives nothing
    mask = np.array([True, True, False, False])
    u = np.zeros((40, 4))
    b = window_bound(np.zeros(4), u, 1.0, linear_p(A, B, C), mask, NOISE, model=LINEAR,
                     extra=("bias_p2a", "bias_p2b"))
    obs_m = observability_matrix(A, C, mask, 40)
    assert np.linalg.matrix_rank(obs_m) == 2
    assert b.rank() == 3  # x0, x1 and the bias of input 2; not x2, x3 or input 3's bias
    r = b.ratio
    assert r["theta1"] < 0.1 and r["omega1"] < 0.1  # seen: far below the prior
    assert r["theta2"] == pytest.approx(1.0) and r["omega2"] == pytest.approx(1.0)
    assert r["bias_p2a"] < 0.5 and r["bias_p2b"] == pytest.approx(1.0)


def test_on_the_crane_the_sets_see_what_their_sensors_can(params):
    from drivers.twin.source import TwinSettings, simulate

    sensors, truth = simulate(TwinSettings(duration_s=6.0, seed=3), params)
    every = ("force_1", "force_2", "payload_kg", "bias_gyro1", "bias_gyro2", "bias_p1a",
             "bias_p1b")
    full = analyse(truth, sensors, params, np.array([True, True, True, True]), extra=every)
    hard = analyse(truth, sensors, params, np.array([False, True, True, False]), extra=every)
    assert full["windows"] == 3  # windows start at 0, 2 and 4 s
    # with s1, theta1 stays pinned whatever else is unknown
    assert full["with_unknowns"]["theta1"] < 1e-4
    # with gyro1,s2 it rests on the torque balance: the unknowns blur it by an order or more
    assert hard["with_unknowns"]["theta1"] > 10 * hard["state_alone"]["theta1"]
    # a cylinder's two pressure biases act only as one force: apart, neither is seen; lumped,
    # the force is
    assert not full["seen"]["bias_p1a"] and not full["seen"]["bias_p1b"]
    assert full["seen"]["force_1"] and full["seen"]["force_2"]
    assert hard["seen"]["bias_gyro1"] and not hard["seen"]["bias_gyro2"]  # gyro2 unmeasured


def test_the_command_prints_a_row_pair_per_set_and_needs_a_truth(tmp_path, capsys):
    from appliance.cli.main import main
    from appliance.recording.files import load, save
    from appliance.recording.json_mcap import Recording

    assert main(["observability", "--sensors", "all;gyro1,s2", "--every", "15"]) == 0
    out = capsys.readouterr().out
    assert "gyro1,s2" in out and "force_1 yes" in out and "bias_gyro2 no" in out
    from appliance.recording.reference import SOURCE_TREE as REFERENCE

    bare = tmp_path / "no-truth.mcap"
    save(bare, Recording(sensors=load(REFERENCE).sensors[:3000]))
    assert main(["observability", str(bare)]) == 2
    assert "no /truth" in capsys.readouterr().err
