"""The crane drawn for Foxglove (appliance.recording.scene): to scale, the cylinders as long
as the model says, the measured pose where the sensors put it."""

import math

import numpy as np
import pytest
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from appliance.recording.scene import (
    RATE_HZ,
    CraneScene,
    Geometry,
    crane_lines,
    measured_angles,
    scene_update,
)
from observers.model.geometry import lift_length, tilt_length, tip_position


@pytest.fixture(scope="module")
def geometry(params):
    return Geometry.of(params)


@pytest.mark.parametrize("theta1,theta2", [(0.26, -1.75), (0.0, -1.2), (0.45, -2.2)])
def test_the_drawing_is_the_model_at_those_angles(geometry, theta1, theta2):
    lines = crane_lines(theta1, theta2, geometry)
    p = geometry.p
    (tx, ty), = lines["tip"]
    assert (tx, ty) == pytest.approx(tip_position(theta1, theta2, p), abs=1e-12)
    assert math.dist(*lines["lift"]) == pytest.approx(lift_length(theta1, p)[0], abs=1e-9)
    assert math.dist(*lines["tilt"]) == pytest.approx(tilt_length(theta2, p)[0], abs=1e-9)
    assert lines["boom"][0] == lines["pillar"][1]  # the boom turns about the pillar's top
    assert lines["jib"][0] == lines["boom"][-1]  # the jib about the boom's end


def test_the_measured_pose_is_the_angles_the_sensors_give(geometry):
    p = geometry.p
    t1, t2 = measured_angles(lift_length(0.3, p)[0], tilt_length(-1.6, p)[0], p)
    assert (t1, t2) == pytest.approx((0.3, -1.6), abs=1e-9)
    assert all(math.isnan(a) for a in measured_angles(math.nan, math.nan, p))


def test_a_scene_has_both_poses_and_leaves_out_one_it_cannot_draw(geometry):
    m = SceneUpdate()
    m.ParseFromString(scene_update(5 * 10**9, (0.26, -1.75), (0.27, -1.74), geometry, 250.0))
    assert [e.id for e in m.entities] == ["estimated", "measured"]
    est = m.entities[0]
    assert est.timestamp.ToNanoseconds() == 5 * 10**9 and len(est.lines) == 6
    assert len(est.spheres) == 1 and est.spheres[0].size.x > 0.08  # the payload, by its mass
    assert m.entities[1].lines[0].color.a < 1  # the measured pose: translucent
    m.ParseFromString(scene_update(0, (0.26, -1.75), (math.nan, -1.7), geometry))
    assert [e.id for e in m.entities] == ["estimated"]


def test_scenes_fall_due_at_their_rate_in_sensor_time(params):
    scene = CraneScene(params)
    n = 1000
    t = np.arange(n, dtype=np.int64) * 1_000_000  # 1 s at 1 kHz
    scene.samples({"seq": np.arange(n), "values": np.full((n, 8), np.nan)})
    x = np.tile([0.26, 0.0, -1.75, 0.0], (n, 1))
    out = scene.estimates({"t_ns": t, "seq": np.arange(n), "x": x})
    assert len(out) == int(RATE_HZ)
    assert [ts for ts, _, _ in out][:3] == [0, 34_000_000, 67_000_000]


def test_the_foxglove_layout_plots_only_what_the_recordings_hold():
    """appliance/recording/foxglove-layout.json: every plotted path is a field of a recorded
    topic's schema, or of what the layout's own scripts output from fields that exist."""
    import json
    import re
    from pathlib import Path

    import appliance.recording as R
    from appliance.recording.proto import MESSAGES
    from appliance.recording.recorder import TOPICS

    layout = json.loads((Path(R.__file__).parent / "foxglove-layout.json").read_text())
    fields = {topic: {f for f, _, _ in MESSAGES[schema.split(".")[1]]}
              for topic, (enc, schema, _) in TOPICS.items() if schema.startswith("boomstate.")
              and schema.split(".")[1] in MESSAGES}
    for node in layout["userNodes"].values():
        src = node["sourceCode"]
        (topic,) = re.findall(r'inputs = \["([^"]+)"\]', src)
        (output,) = re.findall(r'output = "([^"]+)"', src)
        assert set(re.findall(r"\bm\.(\w+)", src)) <= fields[topic], node["name"]
        body = src.split("return", 1)[1]
        fields[output] = set(re.findall(r"(\w+):", body))
    paths = [p["value"] for c in layout["configById"].values() for p in c.get("paths", [])]
    assert len(paths) >= 18
    for path in paths:
        topic, field = path.rsplit(".", 1)
        assert field in fields[topic], path
    panels = set(layout["configById"])
    placed = set(re.findall(r'"([A-Za-z0-9]+![a-z0-9]+)"', json.dumps(layout["layout"])))
    assert placed == panels  # every panel configured is placed, and only those
    assert layout["configById"]["3D!crane"]["topics"] == {"/crane": {"visible": True}}
    assert layout["configById"]["RosOut!events"]["topicToRender"] == "/log"
