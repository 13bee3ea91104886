"""Seeded scene layouts: a city street and an airport terminal hall.

Street cross-section (world x, metres; the ego camera drives at x ~ 0 along +z):
    facades <= -11.5 | sidewalk [-11.5, -7.5] | parking [-7.5, -5.25] | oncoming lane [-5.25, -1.75]
    | ego lane [-1.75, 1.75] | bike lane [1.75, 3.5] | sidewalk [3.5, 8.0] | facades >= 8.0
Street furniture (the unknown classes) stands in a strip next to the kerb; pedestrians walk in a
corridor nearer the facades, so that movers never pass through static objects.
"""

from __future__ import annotations

import numpy as np

from fleetmine.samples.ego import EgoMotion
from fleetmine.samples.objects import build_object
from fleetmine.samples.scene import GroundStyle, Mover, SceneObject, Wall, World

__all__ = ["HEADING", "ROAD", "build_airport", "build_street", "street_facades"]

ROAD = {"ego_lane": (-1.75, 1.75), "oncoming": (-5.25, -1.75), "parking": (-7.5, -5.25),
        "bike": (1.75, 3.5), "sidewalk_r": (3.5, 8.0), "sidewalk_l": (-11.5, -7.5)}
FACADE_COLOURS = ((0.55, 0.5, 0.42), (0.6, 0.38, 0.28), (0.7, 0.68, 0.62), (0.42, 0.44, 0.48),
                  (0.65, 0.55, 0.35), (0.5, 0.28, 0.22), (0.78, 0.75, 0.7), (0.35, 0.38, 0.33))
HEADING = {+1: -np.pi / 2, -1: np.pi / 2}  # yaw of an object moving along +z / -z


class _Builder:
    """Collects objects with sequential track ids and non-overlapping slots per strip."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.objects: list[SceneObject] = []
        self.slots: dict[str, list[tuple[float, float]]] = {}

    def free(self, strip: str, z0: float, z1: float) -> bool:
        return all(z1 <= a or z0 >= b for a, b in self.slots.get(strip, []))

    def add(self, cls: str, mover: Mover, strip: str | None = None, margin: float = 0.3) -> SceneObject | None:
        model = build_object(cls, self.rng)
        if strip is not None:
            half = max(model.dimensions[1], model.dimensions[2]) / 2 + margin
            if not self.free(strip, mover.z - half, mover.z + half):
                return None
            self.slots.setdefault(strip, []).append((mover.z - half, mover.z + half))
        obj = SceneObject(track_id=len(self.objects) + 1, model=model, mover=mover,
                          texture_offset=tuple(self.rng.uniform(0, 50, 3).tolist()))  # type: ignore[arg-type]
        self.objects.append(obj)
        return obj


def street_facades(rng: np.random.Generator, side: int, inner: float, z0: float, z1: float) -> list[Wall]:
    """Building facades along one side of the street (side +1: +x, -1: -x), inner metres from its
    centre line, from z0 to z1; shared by the default and the real-calibrated street."""
    walls: list[Wall] = []
    z = z0
    while z < z1:
        length = rng.uniform(8, 30)
        if rng.random() < 0.15:
            z += rng.uniform(4, 9)  # alley: the backdrop shows through
            continue
        texture = str(rng.choice(["plaster", "brick", "panel", "plaster"]))
        walls.append(Wall(axis="x", at=side * (inner + rng.uniform(0, 1.5)), lo=z, hi=z + length,
                          height=rng.uniform(6, 22), colour=FACADE_COLOURS[int(rng.integers(len(FACADE_COLOURS)))],
                          texture=texture, texel=0.01 if texture != "panel" else 0.02,
                          pattern=str(rng.choice(["windows", "windows", "shops"])),
                          floor_height=rng.uniform(2.9, 3.6), window_pitch=rng.uniform(2.2, 3.4),
                          seed=int(rng.integers(1 << 30))))
        z += length
    walls.append(Wall(axis="x", at=side * (inner + 14), lo=z0, hi=z1, height=rng.uniform(14, 26),
                      colour=(0.5, 0.5, 0.52), texture="plaster", texel=0.02, seed=int(rng.integers(1 << 30))))
    return walls


def _street_traffic(b: _Builder, ego: EgoMotion, duration: float, z_hi: float) -> None:
    rng = b.rng
    for _ in range(int(rng.integers(1, 4))):  # same direction, ahead of the ego and faster than it
        cls = str(rng.choice(["car", "car", "van", "truck", "bus"]))
        v = ego.speed + ego.speed_swing + rng.uniform(0.3, 2.5)
        b.add(cls, Mover(x=rng.normal(0, 0.15), z=rng.uniform(14, 60), vz=v, yaw=HEADING[+1]), strip="ego_lane", margin=4)
    z = rng.uniform(5, 40)
    while z < z_hi + 14 * duration:  # oncoming traffic enters from far ahead
        cls = str(rng.choice(["car", "car", "car", "van", "truck", "bus"]))
        b.add(cls, Mover(x=-3.5 + rng.normal(0, 0.2), z=z, vz=-rng.uniform(8, 14), yaw=HEADING[-1]))
        z += rng.uniform(18, 60)
    z = rng.uniform(-5, 30)
    while z < z_hi:  # cyclists in the bike lane
        direction = 1 if rng.random() < 0.8 else -1
        b.add("cyclist", Mover(x=2.6 + rng.normal(0, 0.15), z=z, vz=direction * rng.uniform(3, 6),
                               yaw=HEADING[direction]))
        z += rng.uniform(25, 70)


def _street_parked(b: _Builder, z_lo: float, z_hi: float) -> None:
    rng = b.rng
    z = z_lo
    while z < z_hi:
        if rng.random() < 0.75:
            cls = str(rng.choice(["car", "car", "car", "van", "truck"]))
            yaw = HEADING[+1] if rng.random() < 0.8 else HEADING[-1]
            b.add(cls, Mover(x=-6.4 + rng.normal(0, 0.1), z=z, yaw=yaw + rng.normal(0, 0.03)), strip="parking", margin=0.5)
        z += rng.uniform(5, 11)


STREET_FURNITURE = ("traffic_cone", "pole", "road_sign", "rubbish_bin", "bench", "potted_tree", "fire_hydrant", "bollard")


def furniture_rows(b, z_lo: float, z_hi: float, *, sides: tuple[tuple[int, float], ...], jitter_m: float,
                   spacing_m: tuple[float, float]) -> None:
    """Rows of street furniture from ``z_lo`` to ``z_hi``: one per (side, x) of ``sides``, each item pushed
    up to ``jitter_m`` outwards, ``spacing_m`` (uniform lo, hi) apart. ``b`` is a layout builder (``rng``, ``add``)."""
    rng = b.rng
    unknown = list(STREET_FURNITURE)
    for side, x in sides:
        z = z_lo + rng.uniform(0, 5)
        while z < z_hi:
            cls = str(rng.choice(unknown))
            yaw = HEADING[+1] + (rng.choice([0, np.pi]) if cls != "road_sign" else np.pi / 2 * (1 - side))
            b.add(cls, Mover(x=x + side * rng.uniform(0, jitter_m), z=z, yaw=float(yaw)), strip=f"furniture{side}")
            z += rng.uniform(*spacing_m)


def _street_furniture(b: _Builder, z_lo: float, z_hi: float) -> None:
    rng = b.rng
    furniture_rows(b, z_lo, z_hi, sides=((+1, 4.1), (-1, -8.0)), jitter_m=0.4, spacing_m=(4, 12))
    for z in rng.uniform(z_lo, z_hi, int(rng.integers(2, 6))):  # cones on the bike-lane line
        b.add("traffic_cone", Mover(x=1.95 + rng.uniform(0, 0.3), z=float(z)), strip="cones")


def _street_pedestrians(b: _Builder, z_lo: float, z_hi: float) -> None:
    rng = b.rng
    for lo, hi, strip in ((5.2, 7.4, "walk_r"), (-10.8, -8.8, "walk_l")):
        z = z_lo + rng.uniform(0, 6)
        while z < z_hi:
            x = rng.uniform(lo, hi)
            if rng.random() < 0.25:
                b.add("person", Mover(x=x, z=z, yaw=float(rng.uniform(-np.pi, np.pi))))
            else:
                d = 1 if rng.random() < 0.5 else -1
                b.add("person", Mover(x=x, z=z, vz=d * rng.uniform(0.8, 1.7), yaw=HEADING[d] + rng.normal(0, 0.05)))
            z += rng.uniform(4, 16)


def build_street(rng: np.random.Generator, *, ego: EgoMotion, duration_s: float) -> World:
    """A straight street with traffic, parked vehicles, street furniture and pedestrians."""
    route = float(ego.position(duration_s)[2])
    z_lo, z_hi = -15.0, route + 110.0
    b = _Builder(rng)
    _street_parked(b, z_lo, z_hi)
    _street_traffic(b, ego, duration_s, z_hi)
    _street_furniture(b, z_lo, z_hi)
    _street_pedestrians(b, z_lo, z_hi)
    walls = street_facades(rng, +1, 8.0, -40, route + 220) + street_facades(rng, -1, 11.5, -40, route + 220)
    crosswalks = tuple(float(z) for z in rng.uniform(20, route + 90, int(rng.integers(0, 3))))
    grey = rng.uniform(0.13, 0.2)
    style = GroundStyle(kind="street", road=(grey, grey, grey * 1.04), sidewalk=tuple(rng.uniform(0.36, 0.48, 3).tolist()),
                        crosswalks=crosswalks)  # type: ignore[arg-type]
    return World(scene="street", walls=tuple(walls), objects=tuple(b.objects), max_distance=100.0, ground=style)


def _airport_people(b: _Builder, z_lo: float, z_hi: float) -> None:
    rng = b.rng
    z = z_lo
    while z < z_hi:
        x = float(rng.choice([-1, 1])) * rng.uniform(1.3, 5.5)
        moving = rng.random() < 0.65
        d = 1 if rng.random() < 0.5 else -1
        v = d * rng.uniform(0.6, 1.5) if moving else 0.0
        yaw = HEADING[d] if moving else float(rng.uniform(-np.pi, np.pi))
        b.add("person", Mover(x=x, z=z, vz=v, yaw=yaw))
        luggage = rng.random()
        if luggage < 0.4:  # a suitcase pulled beside / behind its owner
            b.add("suitcase", Mover(x=x + 0.45, z=z - d * 0.5, vz=v, yaw=yaw))
        elif luggage < 0.6 and moving:  # a trolley pushed ahead of its owner
            b.add("trolley", Mover(x=x, z=z + d * 1.0, vz=v, yaw=yaw + np.pi))
        z += rng.uniform(1.5, 5)


def _airport_furniture(b: _Builder, z_lo: float, z_hi: float) -> None:
    rng = b.rng
    for side in (+1, -1):
        z = z_lo + rng.uniform(0, 3)
        while z < z_hi:
            cls = str(rng.choice(["bench", "bench", "screen", "christmas_tree", "potted_tree", "rubbish_bin",
                                  "suitcase", "trolley"]))
            x = side * rng.uniform(6.0, 6.5)
            yaw = HEADING[+1] if cls != "screen" else (0.0 if side > 0 else np.pi)
            b.add(cls, Mover(x=x, z=z, yaw=float(yaw)), strip=f"wall{side}")
            z += rng.uniform(2.5, 7)


def build_airport(rng: np.random.Generator, *, ego: EgoMotion, duration_s: float) -> World:
    """An airport hall: tiled floor, panelled walls, ceiling, travellers with luggage, furniture."""
    route = float(ego.position(duration_s)[2])
    z_lo, z_hi = -5.0, route + 35.0
    b = _Builder(rng)
    _airport_furniture(b, z_lo, z_hi)
    _airport_people(b, z_lo, z_hi)
    height = 3.6
    wall_kw = dict(height=height, texture="panel", texel=0.015, pattern="posters", floor_height=height)
    walls = [Wall(axis="x", at=7.0, lo=-30, hi=route + 45, colour=(0.75, 0.73, 0.7), seed=int(rng.integers(1 << 30)), **wall_kw),
             Wall(axis="x", at=-7.0, lo=-30, hi=route + 45, colour=(0.7, 0.72, 0.74), seed=int(rng.integers(1 << 30)), **wall_kw),
             Wall(axis="z", at=route + 45, lo=-7, hi=7, colour=(0.6, 0.62, 0.66), seed=int(rng.integers(1 << 30)), **wall_kw),
             Wall(axis="z", at=-30, lo=-7, hi=7, colour=(0.6, 0.62, 0.66), seed=int(rng.integers(1 << 30)), **wall_kw)]
    style = GroundStyle(kind="airport", floor=tuple(rng.uniform(0.45, 0.6, 3).tolist()))  # type: ignore[arg-type]
    return World(scene="airport", walls=tuple(walls), objects=tuple(b.objects), ceiling=-height,
                 max_distance=45.0, ground=style)
