"""Object models of the synthetic world: one builder per class, with per-instance variation.

Each builder draws sizes, colours and textures from ``rng`` and returns an ``ObjectModel`` in
object coordinates (origin bottom centre, x along the length, y down, z along the width).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from fleetmine.core.taxonomy import KNOWN_CLASSES, UNKNOWN_CLASSES
from fleetmine.samples.scene import BOX, ELLIPSOID, FRUSTUM, WHEEL, ObjectModel, Primitive

__all__ = ["BUILDERS", "KNOWN_CLASSES", "UNKNOWN_CLASSES", "build_object"]


RGB = tuple[float, float, float]
PAINTS: tuple[RGB, ...] = ((0.6, 0.05, 0.04), (0.05, 0.1, 0.4), (0.7, 0.7, 0.72), (0.04, 0.04, 0.05),
                           (0.25, 0.26, 0.28), (0.75, 0.55, 0.1), (0.1, 0.3, 0.12), (0.85, 0.85, 0.8),
                           (0.35, 0.05, 0.25), (0.2, 0.4, 0.6))
CLOTHES: tuple[RGB, ...] = ((0.05, 0.05, 0.08), (0.5, 0.08, 0.08), (0.1, 0.2, 0.5), (0.6, 0.6, 0.55),
                            (0.15, 0.35, 0.15), (0.55, 0.4, 0.2), (0.7, 0.5, 0.55), (0.3, 0.3, 0.32),
                            (0.8, 0.7, 0.1), (0.1, 0.45, 0.5))
SKIN: tuple[RGB, ...] = ((0.75, 0.55, 0.42), (0.55, 0.38, 0.26), (0.35, 0.22, 0.14), (0.85, 0.66, 0.55))
GLASS: RGB = (0.05, 0.07, 0.1)
RUBBER: RGB = (0.03, 0.03, 0.03)


def _pick(rng: np.random.Generator, palette: tuple[RGB, ...], jitter: float = 0.06) -> RGB:
    base = np.asarray(palette[int(rng.integers(len(palette)))])
    return tuple(np.clip(base * rng.uniform(1 - jitter * 3, 1 + jitter * 3) + rng.normal(0, jitter / 2, 3),
                         0.01, 0.95).tolist())  # type: ignore[return-value]


def box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float, colour: RGB, **kw: object) -> Primitive:
    """A box spanning [x0, x1] x [y0, y1] x [z0, z1] in object coordinates (y down, so y0 < y1)."""
    return Primitive(kind=BOX, centre=((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2),
                     size=(abs(x1 - x0) / 2, abs(y1 - y0) / 2, abs(z1 - z0) / 2), colour=colour, **kw)  # type: ignore[arg-type]


def frustum(x: float, z: float, y_bottom: float, y_top: float, r_bottom: float, r_top: float, colour: RGB,
            **kw: object) -> Primitive:
    """A vertical cylinder / truncated cone between heights y_bottom > y_top (y down)."""
    return Primitive(kind=FRUSTUM, centre=(x, (y_bottom + y_top) / 2, z),
                     size=(r_bottom, (y_bottom - y_top) / 2, r_top), colour=colour, **kw)  # type: ignore[arg-type]


def wheel(x: float, y: float, z: float, radius: float, half_width: float, colour: RGB = RUBBER,
          **kw: object) -> Primitive:
    """A cylinder with its axis along the object's z (width) axis."""
    kw.setdefault("texture", "metal")
    return Primitive(kind=WHEEL, centre=(x, y, z), size=(radius, 0.0, half_width), colour=colour, **kw)  # type: ignore[arg-type]


def ellipsoid(x: float, y: float, z: float, rx: float, ry: float, rz: float, colour: RGB, **kw: object) -> Primitive:
    return Primitive(kind=ELLIPSOID, centre=(x, y, z), size=(rx, ry, rz), colour=colour, **kw)  # type: ignore[arg-type]


def _model(cls: str, prims: list[Primitive]) -> ObjectModel:
    """The model with its primitives shifted so that the origin is the bottom centre of their bounds."""
    lo = np.min([p.bounds()[0] for p in prims], axis=0)
    hi = np.max([p.bounds()[1] for p in prims], axis=0)
    shift = np.array([(lo[0] + hi[0]) / 2, 0.0, (lo[2] + hi[2]) / 2])
    if np.any(shift):
        prims = [replace(p, centre=tuple((np.asarray(p.centre) - shift).tolist())) for p in prims]
    h, w, length = float(-lo[1]), float(hi[2] - lo[2]), float(hi[0] - lo[0])
    return ObjectModel(cls=cls, known=cls in KNOWN_CLASSES, primitives=tuple(prims), dimensions=(h, w, length))


def _wheels(length: float, width: float, radius: float, axles: tuple[float, ...]) -> list[Primitive]:
    z = width / 2 - 0.13
    return [wheel(ax, -radius, s * z, radius, 0.12) for ax in axles for s in (-1, 1)]


def car(rng: np.random.Generator) -> ObjectModel:
    length, width, height = rng.uniform(3.7, 4.8), rng.uniform(1.65, 1.9), rng.uniform(1.38, 1.6)
    paint = _pick(rng, PAINTS)
    belt = rng.uniform(0.8, 0.95)
    tex = dict(texture="metal", texel=0.01, contrast=0.6)
    cab0, cab1 = -length * rng.uniform(0.28, 0.36), length * rng.uniform(0.12, 0.2)
    prims = [box(-length / 2, length / 2, -belt, -0.28, -width / 2, width / 2, paint, **tex),
             box(cab0, cab1, -height, -belt, -width / 2 + 0.08, width / 2 - 0.08, GLASS, texture="metal", contrast=0.3),
             box(cab0 + 0.1, cab1 - 0.1, -height - 0.02, -height + 0.04, -width / 2 + 0.12, width / 2 - 0.12, paint, **tex),
             box(length / 2 - 0.02, length / 2 + 0.01, -0.75, -0.6, -width / 2 + 0.1, -width / 2 + 0.35, (0.9, 0.9, 0.8)),
             box(length / 2 - 0.02, length / 2 + 0.01, -0.75, -0.6, width / 2 - 0.35, width / 2 - 0.1, (0.9, 0.9, 0.8)),
             box(-length / 2 - 0.01, -length / 2 + 0.02, -0.85, -0.7, -width / 2 + 0.1, width / 2 - 0.1, (0.6, 0.04, 0.03))]
    prims += _wheels(length, width, 0.31, (-length / 2 + 0.8, length / 2 - 0.8))
    return _model("car", prims)


def van(rng: np.random.Generator) -> ObjectModel:
    length, width, height = rng.uniform(4.6, 5.6), rng.uniform(1.9, 2.05), rng.uniform(1.9, 2.5)
    paint = _pick(rng, PAINTS)
    tex = dict(texture="metal", texel=0.01, contrast=0.6)
    nose = rng.uniform(0.7, 1.0)
    prims = [box(-length / 2, length / 2 - nose, -height, -0.32, -width / 2, width / 2, paint, **tex),
             box(length / 2 - nose, length / 2, -1.05, -0.32, -width / 2 + 0.05, width / 2 - 0.05, paint, **tex),
             box(length / 2 - nose - 0.01, length / 2 - nose + 0.3, -height + 0.15, -1.05, -width / 2 + 0.1,
                 width / 2 - 0.1, GLASS, contrast=0.3),
             box(-length / 2 + 0.2, length / 2 - nose - 0.2, -height + 0.2, -height + 0.75, -width / 2 - 0.01,
                 width / 2 + 0.01, GLASS, contrast=0.3)]
    prims += _wheels(length, width, 0.34, (-length / 2 + 0.9, length / 2 - 0.9))
    return _model("van", prims)


def truck(rng: np.random.Generator) -> ObjectModel:
    length, width, height = rng.uniform(6.5, 10.0), rng.uniform(2.3, 2.5), rng.uniform(3.0, 3.7)
    cab_paint, cargo = _pick(rng, PAINTS), _pick(rng, PAINTS[2:4] + PAINTS[7:8] + PAINTS[5:6])
    cab = rng.uniform(1.8, 2.2)
    prims = [box(length / 2 - cab, length / 2, -2.9, -0.45, -width / 2, width / 2, cab_paint, texture="metal", contrast=0.6),
             box(length / 2 - 0.05, length / 2 + 0.01, -2.6, -1.7, -width / 2 + 0.1, width / 2 - 0.1, GLASS, contrast=0.3),
             box(-length / 2, length / 2 - cab - 0.15, -height, -0.9, -width / 2, width / 2, cargo, texture="panel",
                 texel=0.02, contrast=0.8),
             box(-length / 2 + 0.3, length / 2 - 0.3, -0.9, -0.55, -width / 2 + 0.3, width / 2 - 0.3, (0.08, 0.08, 0.08))]
    prims += _wheels(length, width, 0.5, (-length / 2 + 1.2, -length / 2 + 2.3, length / 2 - 1.2))
    return _model("truck", prims)


def bus(rng: np.random.Generator) -> ObjectModel:
    length, width, height = rng.uniform(10.5, 12.5), 2.55, rng.uniform(3.0, 3.3)
    paint = _pick(rng, ((0.8, 0.75, 0.1), (0.7, 0.1, 0.1), (0.1, 0.3, 0.6), (0.85, 0.85, 0.85)))
    prims = [box(-length / 2, length / 2, -height, -0.35, -width / 2, width / 2, paint, texture="metal", contrast=0.5),
             box(-length / 2 + 0.4, length / 2 - 0.2, -height + 0.35, -1.35, -width / 2 - 0.015, width / 2 + 0.015,
                 GLASS, texture="panel", texel=0.02, contrast=0.4),
             box(length / 2 - 0.01, length / 2 + 0.02, -height + 0.3, -1.1, -width / 2 + 0.1, width / 2 - 0.1, GLASS,
                 contrast=0.3)]
    prims += _wheels(length, width, 0.5, (-length / 2 + 2.5, length / 2 - 2.6))
    return _model("bus", prims)


def _person_parts(rng: np.random.Generator, height: float, x: float = 0.0, lean: float = 0.0,
                  legs: bool = True) -> list[Primitive]:
    shirt, trousers, skin = _pick(rng, CLOTHES), _pick(rng, CLOTHES), _pick(rng, SKIN, 0.03)
    hip, shoulder = 0.52 * height, 0.82 * height
    half_w = rng.uniform(0.19, 0.25) * height / 1.75
    fab = dict(texture="fabric", texel=0.004, contrast=0.9)
    parts = [box(x - 0.11 + lean, x + 0.11 + lean, -shoulder, -hip + 0.05, -half_w, half_w, shirt, **fab),
             ellipsoid(x + lean * 1.2, -(shoulder + 0.09 * height), 0.0, 0.1, 0.12 * height / 1.75, 0.09, skin,
                       texture="skin", texel=0.003),
             box(x - 0.05 + lean, x + 0.05 + lean, -shoulder + 0.02, -hip + 0.1, -half_w - 0.09, -half_w - 0.01, shirt, **fab),
             box(x - 0.05 + lean, x + 0.05 + lean, -shoulder + 0.02, -hip + 0.1, half_w + 0.01, half_w + 0.09, shirt, **fab)]
    if legs:
        parts += [box(x - 0.08, x + 0.08, -hip, 0.0, -half_w + 0.02, -0.02, trousers, swing=0.12, **fab),
                  box(x - 0.08, x + 0.08, -hip, 0.0, 0.02, half_w - 0.02, trousers, swing=-0.12, **fab)]
    if rng.random() < 0.35:  # backpack
        parts.append(box(x - 0.3 + lean, x - 0.1 + lean, -shoulder + 0.02, -hip - 0.1, -half_w + 0.05, half_w - 0.05,
                         _pick(rng, CLOTHES), **fab))
    return parts


def person(rng: np.random.Generator) -> ObjectModel:
    return _model("person", _person_parts(rng, rng.uniform(1.5, 1.95)))


def cyclist(rng: np.random.Generator) -> ObjectModel:
    frame_c = _pick(rng, PAINTS)
    r = rng.uniform(0.32, 0.36)
    base = 0.55
    prims = [wheel(-base, -r, 0.0, r, 0.025), wheel(base, -r, 0.0, r, 0.025),
             box(-base, base, -r - 0.28, -r - 0.22, -0.03, 0.03, frame_c),
             box(-0.15, -0.09, -r - 0.55, -r, -0.03, 0.03, frame_c),
             box(base - 0.08, base - 0.02, -r - 0.65, -r, -0.03, 0.03, frame_c),
             box(base - 0.1, base, -r - 0.68, -r - 0.62, -0.28, 0.28, (0.05, 0.05, 0.05))]
    rider_h = rng.uniform(1.6, 1.9)
    body = _person_parts(rng, rider_h * 0.8, x=-0.1, lean=0.18, legs=False)
    lift = r + 0.6 - 0.52 * rider_h * 0.8
    body = [replace(p, centre=(p.centre[0], p.centre[1] - lift, p.centre[2])) for p in body]
    legs_c = _pick(rng, CLOTHES)
    body += [box(-0.15, 0.1, -r - 0.6, -r - 0.15, -0.17, -0.04, legs_c, texture="fabric", texel=0.004),
             box(-0.05, 0.2, -r - 0.6, -r + 0.05, 0.04, 0.17, legs_c, texture="fabric", texel=0.004)]
    return _model("cyclist", prims + body)


def traffic_cone(rng: np.random.Generator) -> ObjectModel:
    h = rng.uniform(0.5, 0.78)
    orange = (0.9, rng.uniform(0.25, 0.4), 0.05)
    rb, rt = 0.16 * h / 0.6, 0.025
    r_at = lambda y: rb + (rt - rb) * (y / h)  # noqa: E731 - radius at height y above the base
    prims = [box(-0.19, 0.19, -0.04, 0.0, -0.19, 0.19, (0.03, 0.03, 0.03)),
             frustum(0, 0, -0.04, -0.45 * h, r_at(0.04), r_at(0.45 * h), orange, contrast=0.4),
             frustum(0, 0, -0.45 * h, -0.65 * h, r_at(0.45 * h), r_at(0.65 * h), (0.9, 0.9, 0.9), contrast=0.3),
             frustum(0, 0, -0.65 * h, -h, r_at(0.65 * h), rt, orange, contrast=0.4)]
    return _model("traffic_cone", prims)


def pole(rng: np.random.Generator) -> ObjectModel:
    h, r = rng.uniform(3.0, 6.0), rng.uniform(0.05, 0.11)
    grey = _pick(rng, ((0.3, 0.31, 0.32), (0.15, 0.16, 0.15), (0.5, 0.5, 0.48)))
    prims = [frustum(0, 0, 0.0, -h, r * 1.3, r, grey, texture="metal", texel=0.005),
             frustum(0, 0, 0.0, -0.5, r * 1.8, r * 1.6, grey, texture="metal", texel=0.005)]
    if rng.random() < 0.5:
        prims.append(box(-0.18, 0.18, -h - 0.25, -h, -0.18, 0.18, (0.2, 0.2, 0.2)))
    return _model("pole", prims)


def road_sign(rng: np.random.Generator) -> ObjectModel:
    h = rng.uniform(2.1, 2.8)
    face = _pick(rng, ((0.75, 0.05, 0.05), (0.05, 0.2, 0.65), (0.85, 0.7, 0.05), (0.85, 0.85, 0.85)), 0.03)
    size = rng.uniform(0.3, 0.42)
    prims = [frustum(0, 0, 0.0, -h, 0.035, 0.035, (0.45, 0.45, 0.45), texture="metal"),
             box(-0.04, 0.0, -h - size, -h + size, -size, size, face, texture="panel", texel=0.004, contrast=0.5),
             box(-0.045, -0.035, -h - size * 0.5, -h + size * 0.5, -size * 0.5, size * 0.5, (0.9, 0.9, 0.9), contrast=0.2)]
    return _model("road_sign", prims)


def rubbish_bin(rng: np.random.Generator) -> ObjectModel:
    h = rng.uniform(0.85, 1.15)
    colour = _pick(rng, ((0.1, 0.3, 0.12), (0.3, 0.3, 0.3), (0.05, 0.05, 0.06), (0.6, 0.45, 0.1)))
    if rng.random() < 0.5:
        r = rng.uniform(0.24, 0.33)
        prims = [frustum(0, 0, 0.0, -h, r * 0.92, r, colour, texture="metal", texel=0.006),
                 frustum(0, 0, -h, -h - 0.06, r * 1.06, r * 1.02, (0.2, 0.2, 0.2))]
    else:
        d = rng.uniform(0.25, 0.35)
        prims = [box(-d, d, -h, 0.0, -d * 1.2, d * 1.2, colour, texture="panel", texel=0.006),
                 box(-d - 0.03, d + 0.03, -h - 0.07, -h, -d * 1.2 - 0.03, d * 1.2 + 0.03, (0.15, 0.15, 0.15))]
    return _model("rubbish_bin", prims)


def bench(rng: np.random.Generator) -> ObjectModel:
    length = rng.uniform(1.4, 2.2)
    wood = _pick(rng, ((0.45, 0.28, 0.12), (0.3, 0.18, 0.08), (0.35, 0.35, 0.38)))
    legs = (0.1, 0.1, 0.1)
    wtex = dict(texture="wood", texel=0.004, contrast=1.0)
    prims = [box(-length / 2, length / 2, -0.48, -0.42, -0.22, 0.22, wood, **wtex),
             box(-length / 2, length / 2, -0.9, -0.55, 0.19, 0.24, wood, **wtex)]
    for x in (-length / 2 + 0.1, length / 2 - 0.1):
        prims += [box(x - 0.03, x + 0.03, -0.42, 0.0, -0.2, -0.14, legs), box(x - 0.03, x + 0.03, -0.9, 0.0, 0.16, 0.22, legs)]
    return _model("bench", prims)


def potted_tree(rng: np.random.Generator) -> ObjectModel:
    pot_r, pot_h = rng.uniform(0.25, 0.4), rng.uniform(0.4, 0.7)
    trunk_h = rng.uniform(1.0, 2.0)
    crown = rng.uniform(0.5, 0.95)
    green = _pick(rng, ((0.12, 0.3, 0.08), (0.2, 0.35, 0.1), (0.08, 0.22, 0.1)))
    pot = _pick(rng, ((0.55, 0.28, 0.15), (0.3, 0.3, 0.32), (0.75, 0.72, 0.65)))
    prims = [frustum(0, 0, 0.0, -pot_h, pot_r * 0.8, pot_r, pot, texture="plaster", texel=0.004),
             frustum(0, 0, -pot_h, -pot_h - trunk_h, 0.06, 0.045, (0.3, 0.2, 0.1), texture="wood", texel=0.003),
             ellipsoid(0, -pot_h - trunk_h - crown * 0.7, 0, crown, crown * rng.uniform(0.8, 1.2), crown, green,
                       texture="foliage", texel=0.008, contrast=1.4)]
    return _model("potted_tree", prims)


def fire_hydrant(rng: np.random.Generator) -> ObjectModel:
    red = _pick(rng, ((0.7, 0.06, 0.04), (0.8, 0.7, 0.05)), 0.03)
    h = rng.uniform(0.6, 0.8)
    prims = [frustum(0, 0, 0.0, -h, 0.13, 0.11, red, texture="metal", texel=0.003),
             ellipsoid(0, -h, 0, 0.12, 0.08, 0.12, red),
             wheel(0, -h * 0.7, 0, 0.05, 0.2, red), box(-0.2, 0.2, -0.05, 0.0, -0.2, 0.2, (0.3, 0.3, 0.3))]
    return _model("fire_hydrant", prims)


def bollard(rng: np.random.Generator) -> ObjectModel:
    h, r = rng.uniform(0.8, 1.1), rng.uniform(0.07, 0.12)
    c = _pick(rng, ((0.2, 0.2, 0.2), (0.6, 0.55, 0.1), (0.5, 0.5, 0.52)))
    prims = [frustum(0, 0, 0.0, -h, r, r, c, texture="metal", texel=0.004),
             frustum(0, 0, -h * 0.78, -h * 0.86, r * 1.02, r * 1.02, (0.9, 0.9, 0.9), contrast=0.2),
             ellipsoid(0, -h, 0, r, r * 0.6, r, c)]
    return _model("bollard", prims)


def suitcase(rng: np.random.Generator) -> ObjectModel:
    h, w, d = rng.uniform(0.5, 0.8), rng.uniform(0.35, 0.5), rng.uniform(0.22, 0.3)
    c = _pick(rng, PAINTS + CLOTHES)
    prims = [box(-d / 2, d / 2, -h - 0.05, -0.05, -w / 2, w / 2, c, texture="panel", texel=0.003, contrast=0.8),
             box(-0.02, 0.02, -h - 0.4, -h - 0.05, -w / 2 + 0.05, -w / 2 + 0.08, (0.2, 0.2, 0.2)),
             box(-0.02, 0.02, -h - 0.4, -h - 0.05, w / 2 - 0.08, w / 2 - 0.05, (0.2, 0.2, 0.2)),
             box(-0.03, 0.03, -h - 0.43, -h - 0.4, -w / 2 + 0.05, w / 2 - 0.05, (0.1, 0.1, 0.1)),
             wheel(-d / 2 + 0.04, -0.04, -w / 2 + 0.05, 0.04, 0.02), wheel(-d / 2 + 0.04, -0.04, w / 2 - 0.05, 0.04, 0.02)]
    return _model("suitcase", prims)


def trolley(rng: np.random.Generator) -> ObjectModel:
    length, width = rng.uniform(0.9, 1.2), rng.uniform(0.55, 0.7)
    metal = _pick(rng, ((0.6, 0.6, 0.62), (0.25, 0.25, 0.3), (0.1, 0.3, 0.6)))
    mt = dict(texture="metal", texel=0.003)
    prims = [box(-length / 2, length / 2, -0.3, -0.26, -width / 2, width / 2, metal, **mt),
             box(-length / 2, -length / 2 + 0.05, -1.0, -0.3, -width / 2, width / 2, metal, texture="panel", texel=0.003),
             box(-length / 2 - 0.25, -length / 2 - 0.2, -1.1, -1.05, -width / 2, width / 2, (0.05, 0.05, 0.05)),
             box(-length / 2 - 0.22, -length / 2, -1.08, -0.3, -width / 2, -width / 2 + 0.04, metal, **mt),
             box(-length / 2 - 0.22, -length / 2, -1.08, -0.3, width / 2 - 0.04, width / 2, metal, **mt)]
    prims += [wheel(x, -0.07, z, 0.07, 0.025) for x in (-length / 2 + 0.1, length / 2 - 0.1) for z in (-width / 2 + 0.08, width / 2 - 0.08)]
    if rng.random() < 0.7:
        c = _pick(rng, PAINTS + CLOTHES)
        prims.append(box(-length / 2 + 0.08, length / 2 - 0.1, -0.3 - rng.uniform(0.25, 0.45), -0.3, -width / 2 + 0.05,
                         width / 2 - 0.05, c, texture="panel", texel=0.003))
    return _model("trolley", prims)


def screen(rng: np.random.Generator) -> ObjectModel:
    w, h = rng.uniform(0.9, 1.6), rng.uniform(0.55, 0.9)
    top = rng.uniform(2.0, 2.5)
    glow = _pick(rng, ((0.1, 0.15, 0.55), (0.05, 0.05, 0.08), (0.5, 0.45, 0.1)), 0.03)
    prims = [box(-0.06, 0.06, -top + 0.05, 0.0, -0.06, 0.06, (0.2, 0.2, 0.22), texture="metal"),
             box(-0.05, 0.05, -top, -top + h, -w / 2, w / 2, (0.12, 0.12, 0.13), texture="metal"),
             box(0.05, 0.06, -top + 0.04, -top + h - 0.04, -w / 2 + 0.04, w / 2 - 0.04, glow, texture="panel",
                 texel=0.002, contrast=1.6, emissive=True),
             box(-0.25, 0.25, -0.04, 0.0, -0.25, 0.25, (0.2, 0.2, 0.22))]
    return _model("screen", prims)


def christmas_tree(rng: np.random.Generator) -> ObjectModel:
    h = rng.uniform(1.8, 3.2)
    r = h * rng.uniform(0.28, 0.36)
    green = _pick(rng, ((0.05, 0.25, 0.08), (0.08, 0.3, 0.12)), 0.03)
    ft = dict(texture="foliage", texel=0.006, contrast=1.5)
    prims = [frustum(0, 0, 0.0, -0.35, 0.3, 0.33, (0.6, 0.1, 0.1), texture="fabric", texel=0.004),
             frustum(0, 0, -0.3, -0.3 - h * 0.4, r, r * 0.55, green, **ft),
             frustum(0, 0, -0.3 - h * 0.3, -0.3 - h * 0.7, r * 0.8, r * 0.3, green, **ft),
             frustum(0, 0, -0.3 - h * 0.6, -0.3 - h, r * 0.55, 0.02, green, **ft)]
    for _ in range(int(rng.integers(4, 9))):
        a, y = rng.uniform(0, 2 * np.pi), rng.uniform(0.35, 0.75)
        rad = r * (1.0 - y) * 0.95 + 0.03
        ball = _pick(rng, ((0.8, 0.1, 0.1), (0.85, 0.7, 0.1), (0.7, 0.7, 0.75)), 0.02)
        prims.append(ellipsoid(rad * np.cos(a), -0.3 - y * h, rad * np.sin(a), 0.07, 0.07, 0.07, ball))
    return _model("christmas_tree", prims)


BUILDERS: dict[str, Callable[[np.random.Generator], ObjectModel]] = {
    "car": car, "van": van, "truck": truck, "bus": bus, "person": person, "cyclist": cyclist,
    "traffic_cone": traffic_cone, "pole": pole, "road_sign": road_sign, "rubbish_bin": rubbish_bin,
    "bench": bench, "potted_tree": potted_tree, "fire_hydrant": fire_hydrant, "bollard": bollard,
    "suitcase": suitcase, "trolley": trolley, "screen": screen, "christmas_tree": christmas_tree,
}


def build_object(cls: str, rng: np.random.Generator) -> ObjectModel:
    """A new instance of class ``cls`` with sizes and colours drawn from ``rng``."""
    return BUILDERS[cls](rng)
