"""The crane drawn for Foxglove's 3D panel: ``foxglove.SceneUpdate`` messages on ``/crane``.

Two entities, to scale, in the boom plane (the crane's x horizontal, y up, drawn as 3D x, z):
``estimated``, the pose the filter estimates, solid; and ``measured``, the pose the cylinder
position sensors give (crane-model.md 3.1: s1, s2 through the inverse kinematics), grey and
translucent, where both are read. Each has the pillar, the main boom, the jib, the lift and
tilt cylinders with the four-bar's links, and the payload at the tip. Beside each scene, the
measured pose's angles as numbers (``boomstate.PoseReading`` on ``/crane/measured``), for the
plots of the angles against their estimates.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from appliance.recording.foxglove import descriptor_set
from appliance.recording.proto import CLASSES
from observers.model import layout as L
from observers.model.geometry import fourbar_cs, lift_angle, tilt_angle
from observers.model.params import CraneParams

SCHEMA = descriptor_set(SceneUpdate)
FRAME = "crane"
#: the scene's rate (Hz): a SceneUpdate at the first step of every 1/RATE_HZ of sensor time
RATE_HZ = 30.0
#: part: (line width m, RGBA of the estimated pose)
PARTS = {"pillar": (0.12, (0.35, 0.35, 0.40, 1.0)), "boom": (0.10, (0.95, 0.65, 0.10, 1.0)),
         "jib": (0.08, (0.95, 0.80, 0.20, 1.0)), "lift": (0.06, (0.20, 0.50, 0.90, 1.0)),
         "tilt": (0.05, (0.20, 0.70, 0.90, 1.0)), "links": (0.03, (0.50, 0.50, 0.55, 1.0))}
MEASURED = (0.7, 0.7, 0.7, 0.45)
#: the payload's sphere: this diameter (m) at no payload, growing with the cube root of mass
PAYLOAD_D0, PAYLOAD_REF_KG = 0.08, 250.0
#: the drawing's coordinates on a grid of 2^-12 m (0.24 mm)
GRID_M = 2.0 ** -12


def _grid(v: float) -> float:
    """v (m) on a grid of GRID_M: a double with its low mantissa bits zero, which zstd
    compresses (the scene took half a megabyte a minute with full doubles)."""
    return round(v / GRID_M) * GRID_M


def _world(theta: float, origin: tuple[float, float], x: float, y: float):
    c, s = math.cos(theta), math.sin(theta)
    return origin[0] + c * x - s * y, origin[1] + s * x + c * y


class Geometry(NamedTuple):
    """What the drawing needs of the crane: the parameter vector, and the lift cylinder's
    pins (folded into lengths and angles in the vector): A1 on the pillar (world), B1 on
    the boom (boom frame)."""

    p: np.ndarray
    a1: tuple[float, float]
    b1: tuple[float, float]

    @classmethod
    def of(cls, params: CraneParams) -> Geometry:
        return cls(params.vector(), tuple(params["geometry.A1"]), tuple(params["geometry.B1"]))


def crane_lines(theta1: float, theta2: float, g: Geometry) -> dict[str, list] | None:
    """The crane's parts as polylines of world points (m) at the joint angles; None where an
    angle is not finite or the four-bar cannot close."""
    p = g.p
    if not (math.isfinite(theta1) and math.isfinite(theta2)):
        return None
    o1 = (float(p[L.O1X]), float(p[L.O1Y]))

    def boom(x, y):
        return _world(theta1, o1, x, y)

    o2 = boom(p[L.O2X], p[L.O2Y])
    ex, ey, fx, fy, _ = fourbar_cs(math.cos(theta2), math.sin(theta2), p)
    if not math.isfinite(fx):
        return None
    a1 = g.a1
    b1, c2, d = boom(*g.b1), boom(p[L.C2X], p[L.C2Y]), boom(p[L.DX], p[L.DY])
    e, f = boom(ex, ey), boom(fx, fy)
    tip = _world(theta1 + theta2, o2, p[L.TX], p[L.TY])
    return {"pillar": [(o1[0], 0.0), o1, a1], "boom": [o1, b1, c2, d, o2],
            "jib": [o2, e, tip], "lift": [a1, b1], "tilt": [c2, f],
            "links": [d, f, e], "tip": [tip]}


def measured_angles(s1: float, s2: float, p: np.ndarray) -> tuple[float, float]:
    """The joint angles the cylinder position sensors give (NaN where one is not read)."""
    t1 = lift_angle(s1, p) if math.isfinite(s1) else math.nan
    t2 = tilt_angle(s2, p) if math.isfinite(s2) else math.nan
    return t1, t2


def _entity(update: SceneUpdate, eid: str, t_ns: int, lines: dict, colour, payload_kg: float):
    ent = update.entities.add(id=eid, frame_id=FRAME, frame_locked=True)
    ent.timestamp.FromNanoseconds(int(t_ns))
    for part, (width, rgba) in PARTS.items():
        ln = ent.lines.add(type=LinePrimitive.LINE_STRIP, thickness=width,
                           scale_invariant=False,
                           color=Color(**dict(zip("rgba", colour or rgba, strict=True))))
        ln.points.extend(Point3(x=_grid(x), y=0.0, z=_grid(y)) for x, y in lines[part])
    d = PAYLOAD_D0 * max(1.0, (max(payload_kg, 0.0) / PAYLOAD_REF_KG * 8) ** (1 / 3)) \
        if math.isfinite(payload_kg) else PAYLOAD_D0
    (x, y), = lines["tip"]
    sp = ent.spheres.add(color=Color(**dict(zip("rgba", colour or (0.55, 0.35, 0.20, 1.0),
                                                strict=True))))
    sp.pose.position.x, sp.pose.position.z = _grid(x), _grid(y - d / 2)
    sp.pose.orientation.w = 1.0
    sp.size.x = sp.size.y = sp.size.z = d


def scene_update(t_ns: int, estimated: tuple[float, float], measured: tuple[float, float],
                 g: Geometry, payload_kg: float = math.nan) -> bytes:
    """A SceneUpdate of both poses at sensor time ``t_ns`` (a pose that cannot be drawn is
    left out)."""
    update = SceneUpdate()
    for eid, angles, colour in (("estimated", estimated, None),
                                ("measured", measured, MEASURED)):
        lines = crane_lines(*angles, g)
        if lines is not None:
            _entity(update, eid, t_ns, lines, colour, payload_kg)
    return update.SerializeToString()


class CraneScene:
    """The recorder's scene writer: picks the steps at RATE_HZ of sensor time from the
    estimate blocks, each with the position sensors' reading of its own sample."""

    def __init__(self, params: CraneParams):
        self.g = Geometry.of(params)
        # the inverse kinematics' kernels loaded now, not by the recorder's first scene (0.8 s)
        scene_update(0, (0.0, 0.0), measured_angles(math.nan, math.nan, self.g.p), self.g)
        measured_angles(1.0, 1.5, self.g.p)
        self.period_ns = int(1e9 / RATE_HZ)
        self.next_ns: int | None = None
        self.readings: dict[int, tuple[float, float]] = {}  # seq: (s1, s2), the last blocks

    def samples(self, block: dict[str, np.ndarray]) -> None:
        if len(self.readings) > 4096:
            self.readings.clear()
        v = block["values"]
        self.readings.update(zip(block["seq"].tolist(),
                                 zip(v[:, L.S1].tolist(), v[:, L.S2].tolist(), strict=True),
                                 strict=True))

    def estimates(self, block: dict[str, np.ndarray]) -> list[tuple[int, bytes, bytes]]:
        """(sensor time, SceneUpdate, PoseReading: the angles the position sensors give) for
        the block's steps that fall due."""
        out = []
        for k, t in enumerate(block["t_ns"].tolist()):
            if self.next_ns is not None and t < self.next_ns:
                continue
            self.next_ns = t - t % self.period_ns + self.period_ns
            x = block["x"][k]
            s1, s2 = self.readings.get(int(block["seq"][k]), (math.nan, math.nan))
            measured = measured_angles(s1, s2, self.g.p)
            out.append((t, scene_update(t, (float(x[0]), float(x[2])), measured, self.g),
                        CLASSES["PoseReading"](t_ns=t, theta1=measured[0],
                                               theta2=measured[1]).SerializeToString()))
        return out
