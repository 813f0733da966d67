"""A simulated run of the twin as a Recording, with its metadata (for ``sim`` and ``demo``)."""

from __future__ import annotations

from appliance import __version__
from appliance.recording.json_mcap import Recording
from drivers.twin.source import TwinSettings, plant_params, simulate
from observers.model.params import CraneParams, load_params


def simulated_recording(settings: TwinSettings, params: CraneParams | None = None) -> Recording:
    """Run the twin and wrap its samples, truth and settings as a Recording; its crane_params
    are the plant's (the nominal crane unless the settings perturb it)."""
    params = params or load_params()
    sensors, truth = simulate(settings, params)
    meta = {
        "boomstate": {"version": __version__},
        "crane_params": plant_params(params, settings).with_payload(
            settings.payload_kg).as_metadata(),
        "twin": {**settings.as_metadata(), "cycle": "work cycle 40 s",
                 "integrator": f"RK4, {settings.substeps} substeps per sample"},
    }
    return Recording(sensors=sensors, truth=truth, metadata=meta)
