"""Rigid transforms and the ``foxglove.FrameTransform`` conversion.

A ``Transform`` maps points from ``child`` into ``parent``: p_parent = R @ p_child + t.
Quaternions are (x, y, z, w), as in Foxglove and ROS.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["Transform", "box_ioa_matrix", "box_iou_matrix", "matrix_to_quaternion", "quaternion_to_matrix"]


def _intersections(a: npt.ArrayLike, b: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], ...]:
    """(len(a), len(b)) intersection areas of (x1, y1, x2, y2) boxes, and the areas of a and of b."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    ix = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    iy = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    return ix * iy, (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]), (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])


def box_iou_matrix(a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(len(a), len(b)) intersection over union of (x1, y1, x2, y2) pixel boxes (0 where a union is empty)."""
    inter, area_a, area_b = _intersections(a, b)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def box_ioa_matrix(a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(len(a), len(b)) intersection over the area of a's box: how much of each box of a lies in each
    box of b (0 where a box of a is empty)."""
    inter, area_a, _ = _intersections(a, b)
    area = np.broadcast_to(area_a[:, None], inter.shape)
    return np.divide(inter, area, out=np.zeros_like(inter), where=area > 0)


def quaternion_to_matrix(q: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(x, y, z, w) unit quaternion to a (3, 3) rotation matrix."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(r: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(3, 3) rotation matrix to an (x, y, z, w) unit quaternion with w >= 0."""
    m = np.asarray(r, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    quat = np.asarray(q)
    quat /= np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat


@dataclass(frozen=True, kw_only=True, eq=False)
class Transform:
    """A timestamped rigid transform from ``child`` to ``parent`` (metres, unit quaternion x,y,z,w)."""

    parent: str
    child: str
    timestamp_ns: int
    translation: npt.NDArray[np.float64]
    rotation: npt.NDArray[np.float64]

    @classmethod
    def from_matrix(cls, *, parent: str, child: str, timestamp_ns: int, matrix: npt.ArrayLike) -> Transform:
        """From a (4, 4) homogeneous matrix (or (3, 4))."""
        m = np.asarray(matrix, dtype=np.float64)
        return cls(parent=parent, child=child, timestamp_ns=timestamp_ns,
                   translation=m[:3, 3].copy(), rotation=matrix_to_quaternion(m[:3, :3]))

    def matrix(self) -> npt.NDArray[np.float64]:
        """The (4, 4) homogeneous matrix mapping child points into the parent frame."""
        m = np.eye(4)
        m[:3, :3] = quaternion_to_matrix(self.rotation)
        m[:3, 3] = self.translation
        return m

    def to_foxglove(self):  # -> foxglove FrameTransform protobuf
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

        msg = FrameTransform(parent_frame_id=self.parent, child_frame_id=self.child)
        msg.timestamp.FromNanoseconds(self.timestamp_ns)
        msg.translation.x, msg.translation.y, msg.translation.z = (float(v) for v in self.translation)
        (msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w) = (float(v) for v in self.rotation)
        return msg

    @classmethod
    def from_foxglove(cls, msg) -> Transform:
        t, r = msg.translation, msg.rotation
        rotation = np.array([r.x, r.y, r.z, r.w]) if (r.x, r.y, r.z, r.w) != (0, 0, 0, 0) else np.array([0, 0, 0, 1.0])
        return cls(parent=msg.parent_frame_id, child=msg.child_frame_id,
                   timestamp_ns=msg.timestamp.ToNanoseconds(),
                   translation=np.array([t.x, t.y, t.z]), rotation=rotation)
