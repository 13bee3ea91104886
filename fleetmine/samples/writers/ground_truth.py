"""Ground truth on disk: KITTI tracking labels, a Parquet table, instance / depth PNGs, poses.

The format is fleetmine's (``fleetmine.core.groundtruth`` reads it; re-exported here). Layout of
``out_dir``:
    label_02.txt        KITTI tracking format, one line per object per frame:
                        frame track_id type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y
                        (type: Car/Van/Truck/Pedestrian/Cyclist/Bus for known classes, the class name
                        otherwise; truncated is the tracking benchmark's level 0/1/2)
    objects.parquet     one row per object per frame with every GTObject field (+ frame, timestamp_ns)
    instances/%06d.png  16-bit instance ids (0 background, else track id)
    depth/%06d.png      16-bit GT depth in mm of the reference camera (0 = nothing / beyond 65.535 m)
    poses.txt           per frame: 12 values, the 3x4 camera->world matrix row-major (KITTI odometry)
    ground_planes.txt   per frame: nx ny nz d (n . p + d = 0, camera frame)
    timestamps.txt      per frame: UTC int nanoseconds
    drive.json          kind, size, seed, scene, domain, calibration
"""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path

import numpy as np

from fleetmine.core import SamplesError
from fleetmine.core.groundtruth import GroundTruth, GTObject, load_ground_truth
from fleetmine.core.taxonomy import KITTI_TYPES
from fleetmine.samples.drive import Drive, SyntheticFrame
from fleetmine.samples.writers.common import AtomicDir

__all__ = ["KITTI_TYPES", "GroundTruth", "GroundTruthSink", "load_ground_truth", "truncation_level",
           "write_ground_truth"]



def truncation_level(truncation: float) -> int:
    """KITTI tracking truncation level: 0 (< 15 %), 1 (< 50 %), 2 (otherwise)."""
    return 0 if truncation < 0.15 else 1 if truncation < 0.5 else 2


def _label_line(index: int, o: GTObject) -> str:
    x1, y1, x2, y2 = o.box2d
    h, w, length = o.dimensions
    x, y, z = o.location
    return (f"{index} {o.track_id} {KITTI_TYPES.get(o.cls, o.cls)} {truncation_level(o.truncation)} {o.occlusion} "
            f"{o.alpha:.6f} {x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f} {h:.6f} {w:.6f} {length:.6f} "
            f"{x:.6f} {y:.6f} {z:.6f} {o.rotation_y:.6f}")


class GroundTruthSink:
    """Frame sink writing the ground truth of ``drive`` into ``out_dir`` (must not exist)."""

    def __init__(self, drive: Drive, out_dir: str | Path) -> None:
        self.drive = drive
        self.out = AtomicDir(Path(out_dir))
        (self.out.path / "instances").mkdir()
        (self.out.path / "depth").mkdir()
        self.labels: list[str] = []
        self.rows: list[dict[str, object]] = []
        self.poses: list[str] = []
        self.planes: list[str] = []
        self.times: list[str] = []

    def add(self, frame: SyntheticFrame) -> None:
        import cv2

        root = self.out.path
        ids = frame.instance_ids
        if ids.max() > 65535:
            raise SamplesError(f"track id {int(ids.max())} does not fit a 16-bit instance PNG")
        cv2.imwrite(str(root / "instances" / f"{frame.index:06d}.png"), ids.astype(np.uint16))
        depth = frame.depth_m
        ok = np.isfinite(depth) & (depth > 0) & (depth < 65.535)
        mm = np.zeros(depth.shape, np.uint16)
        mm[ok] = np.round(depth[ok] * 1000).astype(np.uint16)
        cv2.imwrite(str(root / "depth" / f"{frame.index:06d}.png"), mm)
        for o in frame.objects:
            self.labels.append(_label_line(frame.index, o))
            row: dict[str, object] = {"frame": frame.index, "timestamp_ns": frame.timestamp_ns}
            for f in fields(GTObject):
                row[f.name] = getattr(o, f.name)
            row["alpha"] = o.alpha
            self.rows.append(row)
        self.poses.append(" ".join(f"{v:.9e}" for v in frame.pose[:3].reshape(-1)))
        n, d = frame.ground_plane
        self.planes.append(f"{n[0]:.9e} {n[1]:.9e} {n[2]:.9e} {d:.9e}")
        self.times.append(str(frame.timestamp_ns))

    def _parquet(self, path: Path) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        cols: dict[str, list] = {k: [] for k in ("frame", "timestamp_ns", "track_id", "cls", "known", "x1", "y1",
                                                 "x2", "y2", "x", "y", "z", "h", "w", "l", "rotation_y", "alpha",
                                                 "truncation", "occlusion", "visible_fraction", "distance", "moving",
                                                 "pixels")}
        for r in self.rows:
            box, loc, dims = r["box2d"], r["location"], r["dimensions"]
            flat = {**r, "x1": box[0], "y1": box[1], "x2": box[2], "y2": box[3], "x": loc[0], "y": loc[1],  # type: ignore[index]
                    "z": loc[2], "h": dims[0], "w": dims[1], "l": dims[2]}  # type: ignore[index]
            for k in cols:
                cols[k].append(flat[k])
        types = {"frame": pa.int32(), "timestamp_ns": pa.int64(), "track_id": pa.int32(), "cls": pa.string(),
                 "known": pa.bool_(), "occlusion": pa.int8(), "moving": pa.bool_(), "pixels": pa.int32()}
        table = pa.table({k: pa.array(v, type=types.get(k, pa.float64())) for k, v in cols.items()})
        pq.write_table(table, path)

    def close(self) -> Path:
        root = self.out.path
        (root / "label_02.txt").write_text("".join(line + "\n" for line in self.labels))
        (root / "poses.txt").write_text("".join(line + "\n" for line in self.poses))
        (root / "ground_planes.txt").write_text("".join(line + "\n" for line in self.planes))
        (root / "timestamps.txt").write_text("".join(line + "\n" for line in self.times))
        self._parquet(root / "objects.parquet")
        d = self.drive
        meta = {"kind": d.kind, "size": d.size, "seed": d.seed, "scene": d.scene, "domain": d.domain.name,
                "frames": len(self.times), "width": d.calibration.width, "height": d.calibration.height,
                "P_left": d.calibration.P.reshape(-1).tolist(),
                "baseline": d.rig.baseline if d.rig is not None else 0.0}
        if d.profile != "default":  # the default world's drive.json stays as it was
            meta["world"] = d.profile
        (root / "drive.json").write_text(json.dumps(meta, indent=2) + "\n")
        return self.out.commit()

    def abort(self) -> None:
        self.out.abort()


def write_ground_truth(drive: Drive, out_dir: str | Path) -> Path:
    """Render ``drive`` and write its ground truth into ``out_dir`` (see the module docstring)."""
    from fleetmine.samples.writers.common import feed

    return feed(drive, [GroundTruthSink(drive, out_dir)])[0]
