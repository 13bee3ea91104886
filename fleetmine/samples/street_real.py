"""The ``real-calibrated`` street: the synthetic street tuned towards KITTI's real object statistics.

``build_street`` (the ``default`` world) is left exactly as it was, so every figure pinned on it
keeps its meaning; this module builds a second street profile. What changed, and why (the
KITTI figures are from the 20 KITTI Tracking training sequences in
``../shared/data/real/kitti_tracking_labels``; ``benchmarks/world_vs_kitti.py`` prints both sides):

* **classes**: KITTI's tracks are 66 % cars, 7 % vans, 1.4 % trucks, 1.4 % trams/buses, 20 %
  people, 4 % cyclists (the default street: 28 % cars, 49 % people). Parked rows now line both
  sides (the right row on the sidewalk next to the kerb, as in residential Karlsruhe), vehicle
  choices are car-heavy, pedestrians and cyclists sparser.
* **sizes**: vehicles are rescaled to (h, w, l) drawn from KITTI's per-class mean and standard
  deviation (cars 1.50 x 1.62 x 3.90 m, the default's are 1.50 x 1.78 x 4.25 m).
* **motion**: KITTI's ego car drives at 6.4 m/s on average (the default: 8-12 m/s) and its moving
  cars at 8.1 m/s (the default: 11.8 m/s); the ego speed is drawn from 3-10 m/s and oncoming
  traffic from 5-11 m/s.
* **distances**: parked rows on both sides and fewer far pedestrians move the mass nearer
  (KITTI: 65 % of known object-frames within 30 m; the default: 40 %); a few far vehicles ahead
  (45-80 m) keep the 40-80 m share.
* **what real streets have that the default lacks**: grass verges beyond the sidewalks, front
  gardens with hedges, bushes and trees between the sidewalk and set-back facades, street trees,
  and non-planar terrain: grass mounds and long embankments beside the road (flattened
  ellipsoids rising 0.3-2.5 m out of the ground plane). They are scenery: drawn and occluding,
  background in the ground truth (instance id 0), so mining must treat them as not-objects.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fleetmine.samples.ego import EgoMotion
from fleetmine.samples.layout import HEADING, furniture_rows, street_facades
from fleetmine.samples.objects import (
    _model,
    _pick,
    box,
    build_object,
    ellipsoid,
    frustum,
)
from fleetmine.samples.scene import (
    BOX,
    ELLIPSOID,
    FRUSTUM,
    WHEEL,
    GroundStyle,
    Mover,
    ObjectModel,
    SceneObject,
    World,
)

__all__ = ["KITTI_DIMENSIONS", "build_street_calibrated", "calibrated_ego_speed", "rescale"]

# (h, w, l) mean and standard deviation per class over the KITTI Tracking tracks.
KITTI_DIMENSIONS = {
    "car": ((1.50, 1.62, 3.90), (0.11, 0.10, 0.40)),
    "van": ((2.17, 1.90, 4.93), (0.38, 0.18, 0.79)),
    "truck": ((3.30, 2.54, 9.60), (0.52, 0.25, 2.0)),
    "bus": ((3.30, 2.53, 11.0), (0.15, 0.15, 1.5)),
}
EGO_SPEED = (3.0, 10.0)
GREENS = ((0.08, 0.2, 0.05), (0.12, 0.26, 0.07), (0.06, 0.16, 0.06), (0.16, 0.24, 0.08))
GRASS = ((0.14, 0.24, 0.07), (0.18, 0.25, 0.09), (0.12, 0.2, 0.08))


def calibrated_ego_speed(rng: np.random.Generator) -> float:
    return float(rng.uniform(*EGO_SPEED))


def rescale(model: ObjectModel, dims: tuple[float, float, float]) -> ObjectModel:
    """The model stretched per axis to KITTI dimensions ``dims`` = (h, w, l)."""
    h0, w0, l0 = model.dimensions
    sx, sy, sz = dims[2] / l0, dims[0] / h0, dims[1] / w0
    radial = float(np.sqrt(sx * sz))
    prims = []
    for p in model.primitives:
        cx, cy, cz = p.centre
        a, b, c = p.size
        if p.kind in (BOX, ELLIPSOID):
            size = (a * sx, b * sy, c * sz)
        elif p.kind == FRUSTUM:
            size = (a * radial, b * sy, c * radial)
        else:  # WHEEL: radius follows the height so it stays on the ground
            assert p.kind == WHEEL
            size = (a * sy, b, c * sz)
        prims.append(replace(p, centre=(cx * sx, cy * sy, cz * sz), size=size))
    return ObjectModel(cls=model.cls, known=model.known, primitives=tuple(prims), dimensions=tuple(dims))  # type: ignore[arg-type]


class _Builder:
    """Tracked objects (sequential ids, non-overlapping slots per strip) and untracked scenery."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.objects: list[SceneObject] = []
        self.scenery: list[SceneObject] = []
        self.slots: dict[str, list[tuple[float, float]]] = {}

    def _claim(self, strip: str | None, z: float, half: float) -> bool:
        if strip is None:
            return True
        if not all(z + half <= a or z - half >= b for a, b in self.slots.get(strip, [])):
            return False
        self.slots.setdefault(strip, []).append((z - half, z + half))
        return True

    def add(self, cls: str, mover: Mover, strip: str | None = None, margin: float = 0.3) -> SceneObject | None:
        model = build_object(cls, self.rng)
        if cls in KITTI_DIMENSIONS:
            mean, std = KITTI_DIMENSIONS[cls]
            dims = np.clip(self.rng.normal(mean, std), np.asarray(mean) * 0.75, np.asarray(mean) * 1.3)
            model = rescale(model, tuple(float(v) for v in dims))  # type: ignore[arg-type]
        if not self._claim(strip, mover.z, max(model.dimensions[1], model.dimensions[2]) / 2 + margin):
            return None
        obj = SceneObject(track_id=len(self.objects) + 1, model=model, mover=mover,
                          texture_offset=tuple(self.rng.uniform(0, 50, 3).tolist()))  # type: ignore[arg-type]
        self.objects.append(obj)
        return obj

    def scene(self, model: ObjectModel, x: float, z: float, strip: str | None = None, half: float = 0.0,
              yaw: float = 0.0) -> None:
        if self._claim(strip, z, half):
            self.scenery.append(SceneObject(track_id=0, model=model, mover=Mover(x=x, z=z, yaw=yaw),
                                            texture_offset=tuple(self.rng.uniform(0, 50, 3).tolist())))  # type: ignore[arg-type]


# -- vegetation and terrain (scenery models) -----------------------------------------------------
_LEAF: dict[str, object] = {"texture": "foliage", "texel": 0.02, "contrast": 1.3}


def tree(rng: np.random.Generator) -> ObjectModel:
    trunk_h, trunk_r = rng.uniform(1.6, 3.2), rng.uniform(0.12, 0.28)
    crown = rng.uniform(1.4, 3.2)
    green = _pick(rng, GREENS, 0.04)
    prims = [frustum(0, 0, 0.0, -trunk_h - crown * 0.5, trunk_r * 1.2, trunk_r * 0.7, (0.22, 0.16, 0.1),
                     texture="wood", texel=0.006)]
    for _ in range(int(rng.integers(1, 4))):
        dx, dz = rng.normal(0, crown * 0.3, 2)
        r = crown * rng.uniform(0.6, 1.0)
        prims.append(ellipsoid(dx, -trunk_h - crown * rng.uniform(0.7, 1.1), dz, r, r * rng.uniform(0.8, 1.2), r,
                               green, **_LEAF))
    return _model("tree", prims)


def hedge(rng: np.random.Generator, length: float) -> ObjectModel:
    h, depth = rng.uniform(0.8, 2.2), rng.uniform(0.6, 1.4)
    green = _pick(rng, GREENS, 0.03)
    prims = [box(-length / 2, length / 2, -h, 0.0, -depth / 2, depth / 2, green, **_LEAF)]
    for k in range(int(length // 2.5)):  # an uneven top
        x = -length / 2 + 1.25 + 2.5 * k + rng.uniform(-0.4, 0.4)
        prims.append(ellipsoid(x, -h, 0.0, rng.uniform(0.9, 1.5), rng.uniform(0.1, 0.3), depth / 2 * 0.95, green, **_LEAF))
    return _model("hedge", prims)


def bush(rng: np.random.Generator) -> ObjectModel:
    r = rng.uniform(0.5, 1.4)
    return _model("bush", [ellipsoid(0, -r * 0.6, 0, r * rng.uniform(1.0, 1.6), r * 0.8, r, _pick(rng, GREENS, 0.04),
                                     **_LEAF)])


def mound(rng: np.random.Generator, across: float, along: float, rise: float) -> ObjectModel:
    """A grass mound / embankment: a flattened ellipsoid whose cap rises ``rise`` m above the ground."""
    ry = max(rise * rng.uniform(1.3, 2.0), rise + 0.2)
    grass = _pick(rng, GRASS, 0.03)
    prims = [ellipsoid(0, ry - rise, 0, along / 2, ry, across / 2, grass, texture="foliage", texel=0.015, contrast=0.7)]
    model = _model("mound", prims)
    return replace(model, dimensions=(rise, across, along))


# -- the street ----------------------------------------------------------------------------------
def _traffic(b: _Builder, ego: EgoMotion, duration: float, z_hi: float) -> None:
    rng = b.rng
    z = rng.uniform(6, 14)
    for _ in range(int(rng.integers(1, 4))):  # a queue ahead of the ego, never slower than it (it follows them)
        cls = str(rng.choice(["car", "van", "truck"], p=[0.88, 0.09, 0.03]))
        v = ego.speed + ego.speed_swing + rng.uniform(0.0, 0.8)
        b.add(cls, Mover(x=rng.normal(0, 0.15), z=z, vz=v, yaw=HEADING[+1]), strip="ego_lane", margin=4)
        z += rng.uniform(10, 25)
    for _ in range(int(rng.integers(0, 2))):  # far traffic ahead (45-80 m)
        v = ego.speed + ego.speed_swing + rng.uniform(0.3, 2.0)
        b.add(str(rng.choice(["car"] * 5 + ["van", "bus"])), Mover(x=rng.normal(0, 0.15), z=rng.uniform(45, 80), vz=v,
                                                                    yaw=HEADING[+1]), strip="ego_lane", margin=4)
    z = rng.uniform(10, 50)
    while z < z_hi + 11 * duration:  # oncoming traffic
        cls = str(rng.choice(["car", "van", "truck", "bus"], p=[0.86, 0.08, 0.03, 0.03]))
        b.add(cls, Mover(x=-3.5 + rng.normal(0, 0.2), z=z, vz=-rng.uniform(5, 11), yaw=HEADING[-1]))
        z += rng.uniform(15, 50)
    z = rng.uniform(0, 40)
    while z < z_hi:  # cyclists in the bike lane
        direction = 1 if rng.random() < 0.8 else -1
        b.add("cyclist", Mover(x=2.6 + rng.normal(0, 0.15), z=z, vz=direction * rng.uniform(3, 6), yaw=HEADING[direction]))
        z += rng.uniform(50, 120)


def _parked(b: _Builder, z_lo: float, z_hi: float) -> None:
    rng = b.rng
    for x, strip, fill in ((-6.4, "parking", 0.5), (4.55, "parking_r", 0.3)):
        z = z_lo + rng.uniform(0, 4)
        while z < z_hi:
            if rng.random() < fill:
                cls = str(rng.choice(["car", "van", "truck"], p=[0.9, 0.08, 0.02]))
                yaw = HEADING[+1] if rng.random() < 0.8 else HEADING[-1]
                b.add(cls, Mover(x=x + rng.normal(0, 0.1), z=z, yaw=yaw + rng.normal(0, 0.03)), strip=strip, margin=0.4)
            z += rng.uniform(4.8, 8.0)


def _furniture(b: _Builder, z_lo: float, z_hi: float) -> None:
    furniture_rows(b, z_lo, z_hi, sides=((+1, 7.0), (-1, -8.0)), jitter_m=0.3, spacing_m=(6, 16))


def _pedestrians(b: _Builder, z_lo: float, z_hi: float) -> None:
    rng = b.rng
    for lo, hi in ((5.7, 6.7), (-10.8, -8.8)):
        z = z_lo + rng.uniform(0, 12)
        while z < z_hi:
            x = rng.uniform(lo, hi)
            if rng.random() < 0.15:
                b.add("person", Mover(x=x, z=z, yaw=float(rng.uniform(-np.pi, np.pi))))
            else:
                d = 1 if rng.random() < 0.5 else -1
                b.add("person", Mover(x=x, z=z, vz=d * rng.uniform(0.8, 1.7), yaw=HEADING[d] + rng.normal(0, 0.05)))
            z += rng.uniform(12, 40)


def _gardens(b: _Builder, side: int, inner: float, z_lo: float, z_hi: float) -> float:
    """Front gardens between the sidewalk edge ``inner`` and the facades; returns the facade offset."""
    rng = b.rng
    z = z_lo
    while z < z_hi:
        length = rng.uniform(6, 24)
        kind = rng.random()
        centre = z + length / 2
        if kind < 0.55:  # a hedge along the sidewalk
            b.scene(hedge(rng, length - 0.5), x=side * (inner + rng.uniform(0.5, 1.0)), z=centre, yaw=HEADING[+1])
        elif kind < 0.8:  # a grass bank / embankment
            across, rise = rng.uniform(4, 9), rng.uniform(0.3, 2.5)
            b.scene(mound(rng, across, length, rise), x=side * (inner + across / 2 - 0.6), z=centre, yaw=HEADING[+1])
        for _ in range(int(rng.integers(0, 3))):  # bushes
            b.scene(bush(rng), x=side * (inner + rng.uniform(1.8, 4.5)), z=float(rng.uniform(z, z + length)))
        z += length
    z = z_lo + rng.uniform(0, 8)
    while z < z_hi:  # trees: in the gardens and on the sidewalk's outer edge
        x = side * (inner + rng.uniform(-0.4, 5.0))
        b.scene(tree(rng), x=float(x), z=z, strip=f"trees{side}", half=1.0)
        z += rng.uniform(7, 22)
    return 6.0


def build_street_calibrated(rng: np.random.Generator, *, ego: EgoMotion, duration_s: float) -> World:
    """The ``real-calibrated`` street (see the module docstring)."""
    route = float(ego.position(duration_s)[2])
    z_lo, z_hi = -15.0, route + 110.0
    b = _Builder(rng)
    _parked(b, z_lo, z_hi)
    _traffic(b, ego, duration_s, z_hi)
    _furniture(b, z_lo, z_hi)
    _pedestrians(b, z_lo, z_hi)
    set_back = _gardens(b, +1, 8.0, z_lo, route + 140) + rng.uniform(0, 5)
    set_back_l = _gardens(b, -1, 11.5, z_lo, route + 140) + rng.uniform(0, 5)
    walls = street_facades(rng, +1, 8.0 + set_back, -40, route + 220) + street_facades(rng, -1, 11.5 + set_back_l, -40, route + 220)
    crosswalks = tuple(float(z) for z in rng.uniform(20, route + 90, int(rng.integers(0, 2))))
    grey = rng.uniform(0.13, 0.2)
    style = GroundStyle(kind="street", road=(grey, grey, grey * 1.04), sidewalk=tuple(rng.uniform(0.36, 0.48, 3).tolist()),
                        crosswalks=crosswalks, verge=_pick(rng, GRASS, 0.03))  # type: ignore[arg-type]
    return World(scene="street", walls=tuple(walls), objects=tuple(b.objects), max_distance=100.0, ground=style,
                 scenery=tuple(b.scenery))
