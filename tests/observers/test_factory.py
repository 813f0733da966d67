"""The one factory and the Observer protocol: every observer is built, warmed up and described
the same way, and the callers never need to know which filter they hold."""

import inspect

import numpy as np
import pytest

from appliance.core.errors import ConfigError
from observers.factory import describe_text, make_observer, warm_up
from observers.pf import ParticleFilter
from observers.protocol import Observer, Run
from observers.ukf import Ukf

PROTOCOL = [n for n, v in vars(Observer).items() if inspect.isfunction(v)]


@pytest.mark.parametrize("kind, cls", [("ukf", Ukf), ("pf", ParticleFilter)])
def test_each_kind_implements_the_whole_protocol(kind, cls):
    assert {"step", "run", "reset", "start", "state", "counters", "describe",
            "probe"} <= set(PROTOCOL)
    obs = make_observer(kind, particles=64 if kind == "pf" else None,
                        backend="serial" if kind == "pf" else None)
    assert isinstance(obs, cls) and obs.name == kind
    for name in PROTOCOL:
        assert callable(getattr(obs, name)), name
    x, P = obs.state()
    assert x is obs.x and P is obs.P
    d = obs.describe()
    assert d["observer"] == kind and "backend" in d
    assert obs.counters()["divergences"] == 0
    probe = obs.probe()
    assert type(probe) is cls and probe is not obs and probe.describe()["observer"] == kind


@pytest.mark.parametrize("kind", ["ukf", "pf"])
def test_a_warmed_up_observer_is_untouched_and_runs(kind):
    obs = make_observer(kind, particles=64 if kind == "pf" else None,
                        backend="serial" if kind == "pf" else None)
    x0 = obs.x.copy()
    warm_up(obs)  # on a probe: the observer itself is left as built
    np.testing.assert_array_equal(obs.x, x0)
    z = np.array([[1.0, 1.5, 0.0, 0.0]] * 3)
    u = np.full((3, 4), 4e6)
    present = np.ones((3, 4), np.bool_)
    obs.start(z[0], present[0], u[0])
    run = obs.run(u, u, z, present, np.array([0.0, 1e-3, 1e-3]))
    assert isinstance(run, Run) and run.x.shape == (3, 4)
    assert (run.ess is None) == (kind == "ukf")
    assert np.all(np.isfinite(run.sigma))


def test_particle_options_on_the_ukf_and_unknown_kinds_are_config_errors():
    with pytest.raises(ConfigError, match="particle filter options"):
        make_observer("ukf", particles=100)
    with pytest.raises(ConfigError, match="unknown observer 'kalman'"):
        make_observer("kalman")


def test_the_description_reads_as_a_person_would_say_it():
    assert describe_text({"observer": "ukf", "backend": "cpu"}) == "ukf"
    pf = {"observer": "pf", "particles": 1024, "seed": 0, "backend": "parallel", "threads": 2,
          "resampling": "systematic"}
    assert describe_text(pf) == ("pf (1024 particles, seed 0, systematic resampling, "
                                 "parallel on 2 threads)")
