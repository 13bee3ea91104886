"""Object statistics of street scenes: real KITTI Tracking labels vs the synthetic street.

Both sides are reduced to the same table (``SceneStatistics``), counted over object-frames (one
object in one frame) within ``MAX_DISTANCE_M`` of the camera, unless said otherwise:

* ``classes``: share of *tracks* per class group (car, van, truck, bus/tram, person, cyclist);
* ``distance``: share of object-frames per distance bin (m; distance from the camera to the 3D
  box centre), for all known classes and for cars;
* ``sizes``: mean (h, w, l) per class group;
* ``occlusion``: share of object-frames per occlusion level 0..3; ``truncated``: share with
  truncation > 0.1;
* ``moving``: share of tracks (>= 5 frames) that move in the world (vehicles, cyclists > 1 m/s,
  people > 0.4 m/s); ``speed``: mean speed of the moving ones (m/s), per class group;
* ``per_frame``: mean known objects per frame.

KITTI: ``label_02/<seq>.txt`` rows (``DontCare`` and ``Misc`` left out), and for motion the OXTS
poses (pykitti's Mercator pose) with the sequence's ``calib/<seq>.txt`` (camera -> IMU).
Synthetic: the rendered left camera's ground truth (``gt.objects_in_frame``) and the world's
movers. No third-party reader is used, so ``fleetmine.samples`` stays free of the ingest stage.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

import numpy as np
import numpy.typing as npt

__all__ = [
    "DISTANCE_BINS",
    "MAX_DISTANCE_M",
    "ObjectFrame",
    "SceneStatistics",
    "distance_gap",
    "drive_object_frames",
    "kitti_object_frames",
    "statistics",
]

MAX_DISTANCE_M = 80.0
MIN_BOX_HEIGHT_PX = 10.0
"""Object-frames with a smaller 2D box (full resolution) are left out on both sides: KITTI's
annotators skipped what the synthetic ground truth lists down to a few pixels."""
DISTANCE_BINS = (0.0, 10.0, 20.0, 30.0, 40.0, 60.0, 80.0)
GROUPS = ("car", "van", "truck", "bus", "person", "cyclist")
_KITTI_GROUP = {"Car": "car", "Van": "van", "Truck": "truck", "Tram": "bus", "Pedestrian": "person",
                "Person_sitting": "person", "Cyclist": "cyclist"}
_MOVING_SPEED = {"person": 0.4}
_MOVING_DEFAULT = 1.0
_EARTH_RADIUS_M = 6378137.0


@dataclass(frozen=True, kw_only=True)
class ObjectFrame:
    """One object in one frame (camera frame of the reference camera)."""

    source: str  # sequence or drive id (tracks are unique per source)
    track: int
    frame: int
    group: str
    distance: float
    dimensions: tuple[float, float, float]
    occlusion: int
    truncation: float
    speed: float  # world speed of the track (m/s), NaN if unknown
    box_height: float  # pixels, at the sensor's full resolution


@dataclass(frozen=True, kw_only=True)
class SceneStatistics:
    """The statistics table of one side (see the module docstring)."""

    label: str
    object_frames: int
    tracks: int
    frames: int
    classes: Mapping[str, float]
    distance: Mapping[str, float]
    distance_car: Mapping[str, float]
    sizes: Mapping[str, tuple[float, float, float]]
    occlusion: Mapping[int, float]
    truncated: float
    moving: Mapping[str, float]
    speed: Mapping[str, float]
    per_frame: float


def _bin_names() -> list[str]:
    return [f"{int(a)}-{int(b)}" for a, b in pairwise(DISTANCE_BINS)]


def _shares(values: Iterable[float]) -> dict[str, float]:
    v = np.asarray(list(values), np.float64)
    counts, _ = np.histogram(v, bins=DISTANCE_BINS)
    total = max(int(counts.sum()), 1)
    return {name: float(c) / total for name, c in zip(_bin_names(), counts, strict=True)}


def statistics(label: str, rows: Sequence[ObjectFrame], frames: int) -> SceneStatistics:
    """Reduce object-frames (already limited to known classes) to the statistics table."""
    rows = [r for r in rows if r.distance <= MAX_DISTANCE_M and r.box_height >= MIN_BOX_HEIGHT_PX]
    tracks: dict[tuple[str, int], list[ObjectFrame]] = defaultdict(list)
    for r in rows:
        tracks[(r.source, r.track)].append(r)
    n_tracks = max(len(tracks), 1)
    by_class = Counter(t[0].group for t in tracks.values())
    sizes = {}
    for g in GROUPS:
        dims = [r.dimensions for r in rows if r.group == g]
        if dims:
            sizes[g] = tuple(float(v) for v in np.mean(dims, axis=0))
    moving: dict[str, float] = {}
    speed: dict[str, float] = {}
    for g in GROUPS:
        speeds = [t[0].speed for t in tracks.values() if t[0].group == g and len(t) >= 5 and np.isfinite(t[0].speed)]
        if speeds:
            s = np.asarray(speeds)
            moves = s > _MOVING_SPEED.get(g, _MOVING_DEFAULT)
            moving[g] = float(moves.mean())
            speed[g] = float(s[moves].mean()) if moves.any() else 0.0
    occ = Counter(r.occlusion for r in rows)
    return SceneStatistics(
        label=label, object_frames=len(rows), tracks=len(tracks), frames=frames,
        classes={g: by_class.get(g, 0) / n_tracks for g in GROUPS},
        distance=_shares(r.distance for r in rows),
        distance_car=_shares(r.distance for r in rows if r.group == "car"),
        sizes=sizes, occlusion={k: occ.get(k, 0) / max(len(rows), 1) for k in range(4)},
        truncated=float(np.mean([r.truncation > 0.1 for r in rows])) if rows else 0.0,
        moving=moving, speed=speed, per_frame=len(rows) / max(frames, 1))


def distance_gap(a: SceneStatistics, b: SceneStatistics) -> float:
    """Total-variation distance (0..1) between two distance distributions of known object-frames."""
    return 0.5 * sum(abs(a.distance[k] - b.distance[k]) for k in a.distance)


# -- KITTI Tracking labels ---------------------------------------------------------------------
def _calib_matrices(path: Path) -> dict[str, npt.NDArray[np.float64]]:
    out = {}
    for line in path.read_text().splitlines():
        head, _, rest = line.replace(":", " ", 1).partition(" ")
        if head and rest.strip():
            out[head] = np.array([float(v) for v in rest.split()])
    return out


def _homogeneous(m34: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    m = np.eye(4)
    m[:3, :] = m34.reshape(3, 4)
    return m


def _imu_from_cam(path: Path) -> npt.NDArray[np.float64]:
    c = _calib_matrices(path)
    rect = np.eye(4)
    rect[:3, :3] = c.get("R_rect", np.eye(3).ravel()).reshape(3, 3)
    cam_from_velo = rect @ _homogeneous(c["Tr_velo_cam"])
    velo_from_imu = _homogeneous(c["Tr_imu_velo"])
    return np.linalg.inv(cam_from_velo @ velo_from_imu)


def _oxts_poses(path: Path) -> list[npt.NDArray[np.float64]]:
    """World <- IMU per OXTS line (pykitti's Mercator pose, origin at the first packet)."""
    poses = []
    scale = origin = None
    for line in path.read_text().splitlines():
        v = [float(x) for x in line.split()]
        lat, lon, alt, roll, pitch, yaw = v[:6]
        if scale is None:
            scale = np.cos(lat * np.pi / 180.0)
        t = np.array([scale * lon * np.pi * _EARTH_RADIUS_M / 180.0,
                      scale * _EARTH_RADIUS_M * np.log(np.tan((90.0 + lat) * np.pi / 360.0)), alt])
        origin = t if origin is None else origin
        cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
        r = (np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]) @ np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
             @ np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]]))
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = r, t - origin
        poses.append(m)
    return poses


def kitti_object_frames(root: str | Path) -> tuple[list[ObjectFrame], int]:
    """Object-frames of every sequence under ``root/training`` (or ``root``) and the frame count."""
    base = Path(root)
    base = base / "training" if (base / "training" / "label_02").is_dir() else base
    rows: list[ObjectFrame] = []
    frames = 0
    for label in sorted((base / "label_02").glob("*.txt")):
        seq = label.stem
        poses = _oxts_poses(base / "oxts" / f"{seq}.txt") if (base / "oxts" / f"{seq}.txt").is_file() else []
        imu_cam = _imu_from_cam(base / "calib" / f"{seq}.txt") if poses else np.eye(4)
        raw: list[tuple[int, int, str, tuple[float, float, float], npt.NDArray[np.float64], int, float]] = []
        last = -1
        for line in label.read_text().splitlines():
            p = line.split()
            if len(p) < 17:
                continue
            last = max(last, int(p[0]))
            group = _KITTI_GROUP.get(p[2])
            if group is None:
                continue
            h, w, length = (float(x) for x in p[10:13])
            loc = np.array([float(x) for x in p[13:16]])
            centre = loc - np.array([0.0, h / 2, 0.0])
            raw.append((int(p[0]), int(p[1]), group, (h, w, length), centre, int(p[4]), float(p[3]),
                        float(p[9]) - float(p[7])))
        frames += last + 1
        speeds = _track_speeds(raw, poses, imu_cam)
        rows += [ObjectFrame(source=seq, track=tid, frame=f, group=g, distance=float(np.linalg.norm(c)),
                             dimensions=d, occlusion=min(max(o, 0), 3), truncation=t, speed=speeds.get(tid, np.nan),
                             box_height=bh)
                 for f, tid, g, d, c, o, t, bh in raw]
    return rows, frames


def _track_speeds(raw: Sequence[tuple], poses: Sequence[npt.NDArray[np.float64]],
                  imu_cam: npt.NDArray[np.float64]) -> dict[int, float]:
    if not poses:
        return {}
    world: dict[int, list[tuple[int, npt.NDArray[np.float64]]]] = defaultdict(list)
    for f, tid, _, _, centre, *_ in raw:
        if f < len(poses):
            world[tid].append((f, (poses[f] @ imu_cam @ np.append(centre, 1.0))[:2]))
    out = {}
    for tid, seen in world.items():
        seen.sort(key=lambda s: s[0])
        (f0, p0), (f1, p1) = seen[0], seen[-1]
        if f1 > f0:
            out[tid] = float(np.linalg.norm(p1 - p0) / ((f1 - f0) * 0.1))
    return out


# -- the synthetic street ------------------------------------------------------------------------
def drive_object_frames(drive, *, stride: int = 1) -> tuple[list[ObjectFrame], int]:
    """Object-frames of the known classes in a synthetic drive (the left camera's ground truth,
    every ``stride``-th frame; rendered without shadows, which do not change the ground truth)."""
    from fleetmine.samples.gt import objects_in_frame
    from fleetmine.samples.render import render

    speeds = {o.track_id: float(np.hypot(o.mover.vx, o.mover.vz)) for o in drive.world.objects}
    rows: list[ObjectFrame] = []
    indices = range(0, len(drive), stride)
    for index in indices:
        t, pose = drive.time_s(index), drive.pose(index)
        layers = render(drive.world, drive.setup.view, pose, t, drive.domain, None)
        for o in objects_in_frame(drive.world, layers, drive.setup.view, pose, t, drive.ego.yaw(t)):
            if not o.known:
                continue
            rows.append(ObjectFrame(source=f"seed{drive.seed}", track=o.track_id, frame=index, group=o.cls,
                                    distance=o.distance, dimensions=o.dimensions, occlusion=o.occlusion,
                                    truncation=o.truncation, speed=speeds[o.track_id],
                                    box_height=(o.box2d[3] - o.box2d[1] + 1) / drive.setup.scale))
    return rows, len(indices)
