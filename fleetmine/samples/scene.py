"""Scene description of the synthetic world: primitives, object models, movers and static layout.

Coordinate frames:
    world: x right of the road direction, y down, z along the road (metres); the ground is y = 0.
    object: origin at the bottom centre of the 3D box, x along the length, y down, z along the width
        (KITTI object convention); ``yaw`` is the KITTI ``rotation_y`` in the world frame, so an
        object heading along +z has yaw = -pi/2.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

__all__ = [
    "BOX", "ELLIPSOID", "FRUSTUM", "WHEEL", "GroundStyle", "Mover", "ObjectModel", "Primitive", "SceneObject", "Wall", "World",
    "rot_y",
]

BOX, FRUSTUM, WHEEL, ELLIPSOID = 0, 1, 2, 3
"""Primitive kinds. BOX size = half extents; FRUSTUM (vertical axis) size = (r_bottom, half height, r_top);
WHEEL (axis along local z) size = (radius, unused, half width); ELLIPSOID size = radii."""

F64 = npt.NDArray[np.float64]


def rot_y(angle: float) -> F64:
    """Rotation about the y axis, KITTI convention: R @ (1, 0, 0) = (cos a, 0, -sin a)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True, kw_only=True, eq=False)
class Primitive:
    """One solid of an object model, in object coordinates.

    Attributes:
        kind: BOX, FRUSTUM, WHEEL or ELLIPSOID.
        centre: (3,) centre in object coordinates (m).
        size: (3,) kind-specific sizes (see the kind constants).
        colour: linear RGB albedo in [0, 1].
        texture: texture name (fleetmine.samples.textures.TEXTURES).
        texel: texture texel size in metres.
        contrast: texture amplitude.
        emissive: shown at its colour, unlit (screens, lamps).
        swing: walking swing amplitude along the object x axis (m, signed; legs of walkers).
    """

    kind: int
    centre: tuple[float, float, float]
    size: tuple[float, float, float]
    colour: tuple[float, float, float]
    texture: str = "metal"
    texel: float = 0.01
    contrast: float = 1.0
    emissive: bool = False
    swing: float = 0.0

    def bounds(self) -> tuple[F64, F64]:
        """Axis-aligned (min, max) corners in object coordinates."""
        c = np.asarray(self.centre, dtype=np.float64)
        sx, sy, sz = self.size
        if self.kind == FRUSTUM:
            r = max(sx, sz)
            half = np.array([r, sy, r])
        elif self.kind == WHEEL:
            half = np.array([sx, sx, sz])
        else:
            half = np.array([sx, sy, sz])
        return c - half, c + half


@dataclass(frozen=True, kw_only=True, eq=False)
class ObjectModel:
    """The shape of one object instance: class, primitives and KITTI dimensions (h, w, l)."""

    cls: str
    known: bool
    primitives: tuple[Primitive, ...]
    dimensions: tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class Mover:
    """Piecewise-constant motion: position (x, z) at time 0, velocity (vx, vz) m/s, yaw, active span.

    ``start_s``/``stop_s`` bound the time the object exists (it is absent outside).
    """

    x: float
    z: float
    vx: float = 0.0
    vz: float = 0.0
    yaw: float = 0.0
    start_s: float = -1e9
    stop_s: float = 1e9

    @property
    def moving(self) -> bool:
        return bool(self.vx or self.vz)

    def position(self, t: float) -> tuple[float, float]:
        return self.x + self.vx * t, self.z + self.vz * t

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.stop_s


@dataclass(frozen=True, kw_only=True, eq=False)
class SceneObject:
    """An object with a track id: its model, its motion and an appearance offset for its textures."""

    track_id: int
    model: ObjectModel
    mover: Mover
    texture_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    STRIDE_M = 1.4
    """Distance walked per gait cycle."""

    def primitives(self, t: float) -> tuple[Primitive, ...]:
        """The model's primitives at time t: legs of a moving walker swing with the gait phase."""
        prims = self.model.primitives
        if not self.mover.moving or not any(p.swing for p in prims):
            return prims
        walked = float(np.hypot(self.mover.vx, self.mover.vz)) * t
        phase = np.sin(2 * np.pi * walked / self.STRIDE_M + self.track_id)
        return tuple(replace(p, centre=(p.centre[0] + p.swing * phase, p.centre[1], p.centre[2])) if p.swing else p
                     for p in prims)

    def pose(self, t: float) -> tuple[F64, F64]:
        """(R (3, 3), bottom centre (3,)) in the world at time t (s)."""
        x, z = self.mover.position(t)
        return rot_y(self.mover.yaw), np.array([x, 0.0, z])


@dataclass(frozen=True, kw_only=True, eq=False)
class Wall:
    """A vertical rectangle: plane ``axis`` ('x' or 'z') = ``at``, spanning [lo, hi] along the other
    horizontal axis and world y in [-height, -base]; ``pattern`` selects windows/doors/posters."""

    axis: str
    at: float
    lo: float
    hi: float
    height: float
    colour: tuple[float, float, float]
    texture: str = "plaster"
    texel: float = 0.012
    contrast: float = 1.0
    pattern: str = "windows"
    base: float = 0.0
    window_colour: tuple[float, float, float] = (0.08, 0.1, 0.13)
    floor_height: float = 3.2
    window_pitch: float = 2.6
    seed: int = 0


@dataclass(frozen=True, kw_only=True)
class GroundStyle:
    """Colours and markings of the ground (street) or floor (airport); linear RGB."""

    kind: str = "street"
    road: tuple[float, float, float] = (0.16, 0.16, 0.17)
    bike_lane: tuple[float, float, float] = (0.3, 0.13, 0.11)
    sidewalk: tuple[float, float, float] = (0.42, 0.41, 0.39)
    kerb: tuple[float, float, float] = (0.55, 0.55, 0.53)
    marking: tuple[float, float, float] = (0.8, 0.8, 0.78)
    crosswalks: tuple[float, ...] = ()
    floor: tuple[float, float, float] = (0.55, 0.52, 0.48)
    carpet: tuple[float, float, float] = (0.25, 0.08, 0.1)
    ceiling: tuple[float, float, float] = (0.7, 0.7, 0.72)
    verge: tuple[float, float, float] | None = None
    """Street: grass beyond the sidewalks (world x > 8 or < -11.5) instead of paving; None = paving."""


@dataclass(frozen=True, kw_only=True, eq=False)
class World:
    """Everything in a drive except the camera: layout kind, walls, objects and ground parameters.

    Attributes:
        scene: ``street`` or ``airport``.
        walls: facades / indoor walls.
        objects: every object with a track id (ids are unique, 1-based).
        ceiling: world y of the ceiling (indoor), None outdoors.
        max_distance: objects beyond this distance (m) from the camera are not drawn.
        ground: ground / floor colours and markings.
        scenery: untracked static solids drawn like objects but not in the ground truth
            (vegetation, terrain mounds beside the road; their pixels are background, id 0).
    """

    scene: str
    walls: tuple[Wall, ...]
    objects: tuple[SceneObject, ...]
    ceiling: float | None = None
    max_distance: float = 100.0
    ground: GroundStyle = field(default_factory=GroundStyle)
    scenery: tuple[SceneObject, ...] = ()
