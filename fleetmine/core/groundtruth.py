"""The ground-truth directory format and its reader (written by ``fleetmine samples make`` /
``fleetmine.samples.write_ground_truth``, or by any tool that writes the same layout).

Layout of a ground-truth directory:
    label_02.txt        KITTI tracking format, one line per object per frame:
                        frame track_id type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y
    objects.parquet     one row per object per frame: frame, timestamp_ns, track_id, cls, known,
                        x1 y1 x2 y2 (inclusive pixels), x y z, h w l, rotation_y, alpha, truncation,
                        occlusion, visible_fraction, distance, moving, pixels (the GTObject fields)
    instances/%06d.png  16-bit instance ids (0 background, else track id)
    depth/%06d.png      16-bit GT depth in mm of the reference camera (0 = nothing / beyond 65.535 m)
    poses.txt           per frame: 12 values, the 3x4 camera->world matrix row-major (KITTI odometry)
    ground_planes.txt   per frame: nx ny nz d (n . p + d = 0, camera frame)
    timestamps.txt      per frame: UTC int nanoseconds (the reference camera's log time)
    drive.json          kind, size, seed, scene, domain, frames, width, height, P_left, baseline

Conventions (KITTI): camera frame x right, y down, z forward; ``location`` is the bottom centre
of the 3D box in the camera frame, ``dimensions`` are (h, w, l) in metres, ``rotation_y`` the
yaw about the camera y axis in [-pi, pi). Boxes are (x1, y1, x2, y2) pixels, inclusive.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import ContractError

__all__ = ["GTObject", "GroundTruth", "load_ground_truth", "wrap_angle"]


@dataclass(frozen=True, kw_only=True)
class GTObject:
    """Ground truth of one object in one frame (reference camera).

    Attributes:
        track_id: id constant over the drive (also the value in the instance-id image).
        cls: class name; ``known`` says whether it is one of KNOWN_CLASSES.
        box2d: (x1, y1, x2, y2) of the visible pixels, inclusive pixel coordinates.
        location: (x, y, z) bottom centre of the 3D box, camera frame (m).
        dimensions: (h, w, l) in m.
        rotation_y: yaw about the camera y axis (rad, KITTI convention).
        truncation: fraction of the projected 3D box outside the image, 0..1.
        occlusion: KITTI level 0..3 from ``visible_fraction``.
        visible_fraction: visible pixels / pixels without occluders (truncation not counted).
        distance: Euclidean distance from the camera to the 3D box centre (m).
        moving: whether the object moves in the world.
        pixels: number of visible pixels.
    """

    track_id: int
    cls: str
    known: bool
    box2d: tuple[float, float, float, float]
    location: tuple[float, float, float]
    dimensions: tuple[float, float, float]
    rotation_y: float
    truncation: float
    occlusion: int
    visible_fraction: float
    distance: float
    moving: bool
    pixels: int = 0

    @property
    def alpha(self) -> float:
        """KITTI observation angle: rotation_y - atan2(x, z), wrapped to [-pi, pi)."""
        return wrap_angle(self.rotation_y - float(np.arctan2(self.location[0], self.location[2])))


def wrap_angle(angle: float) -> float:
    """``angle`` (rad) wrapped to [-pi, pi)."""
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


@dataclass(frozen=True, kw_only=True, eq=False)
class GroundTruth:
    """Ground truth read back from ``write_ground_truth`` output.

    Attributes:
        root: the directory.
        meta: drive.json contents.
        timestamps_ns: per frame.
        poses: (N, 4, 4) camera->world.
        ground_planes: per frame (n (3,), d).
        objects: per frame, the GTObjects (from objects.parquet).
    """

    root: Path
    meta: dict[str, object]
    timestamps_ns: list[int]
    poses: npt.NDArray[np.float64]
    ground_planes: list[tuple[npt.NDArray[np.float64], float]]
    objects: list[list[GTObject]]

    def __len__(self) -> int:
        return len(self.timestamps_ns)

    def instance_ids(self, index: int) -> npt.NDArray[np.int32]:
        """(H, W) int32 instance ids of frame ``index``, read on demand."""
        return self._png(self.root / "instances" / f"{index:06d}.png").astype(np.int32)

    def depth_m(self, index: int) -> npt.NDArray[np.float32]:
        """(H, W) float32 GT depth in metres of frame ``index``, NaN where invalid."""
        mm = self._png(self.root / "depth" / f"{index:06d}.png")
        out = mm.astype(np.float32) / 1000.0
        out[mm == 0] = np.nan
        return out

    @staticmethod
    def _png(path: Path) -> npt.NDArray[np.uint16]:
        import cv2

        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ContractError(f"ground-truth image {str(path)!r} is missing or does not decode")
        return image


def _objects(path: Path, frames: int) -> list[list[GTObject]]:
    import pyarrow.parquet as pq

    per_frame: list[list[GTObject]] = [[] for _ in range(frames)]
    for r in pq.read_table(path).to_pylist():
        per_frame[r["frame"]].append(GTObject(
            track_id=r["track_id"], cls=r["cls"], known=r["known"], box2d=(r["x1"], r["y1"], r["x2"], r["y2"]),
            location=(r["x"], r["y"], r["z"]), dimensions=(r["h"], r["w"], r["l"]), rotation_y=r["rotation_y"],
            truncation=r["truncation"], occlusion=r["occlusion"], visible_fraction=r["visible_fraction"],
            distance=r["distance"], moving=r["moving"], pixels=r["pixels"]))
    return per_frame


def load_ground_truth(out_dir: str | Path) -> GroundTruth:
    """Read a ground-truth directory (the layout in the module docstring); ContractError if it is
    incomplete."""
    root = Path(out_dir)
    try:
        meta = json.loads((root / "drive.json").read_text())
        times = [int(line) for line in (root / "timestamps.txt").read_text().split()]
        pose_rows = np.loadtxt(root / "poses.txt", ndmin=2)
        plane_rows = np.loadtxt(root / "ground_planes.txt", ndmin=2)
    except (OSError, ValueError) as err:
        raise ContractError(f"{str(root)!r} is not a complete ground-truth directory: {err}") from err
    poses = np.tile(np.eye(4), (len(times), 1, 1))
    poses[:, :3, :] = pose_rows.reshape(-1, 3, 4)
    planes = [(row[:3].copy(), float(row[3])) for row in plane_rows]
    return GroundTruth(root=root, meta=meta, timestamps_ns=times, poses=poses, ground_planes=planes,
                       objects=_objects(root / "objects.parquet", len(times)))
