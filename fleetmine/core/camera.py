"""Camera and stereo-rig calibration, with conversions to and from ``foxglove.CameraCalibration``.

Conventions: pinhole model of the *rectified* image unless ``distortion_model``/``D`` say
otherwise; K is 3x3, R (rectification) 3x3, P (projection) 3x4, all row-major float64. Camera
frame as in KITTI: x right, y down, z forward, metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import ContractError

__all__ = ["CameraCalibration", "StereoRig"]

FloatArray = npt.NDArray[np.float64]


def _as_matrix(value: object, shape: tuple[int, ...], name: str) -> FloatArray:
    array = np.asarray(value, dtype=np.float64)
    if array.size != int(np.prod(shape)):
        raise ContractError(f"calibration {name} needs {int(np.prod(shape))} values, got {array.size}")
    array = array.reshape(shape).copy()
    array.setflags(write=False)
    return array


@dataclass(frozen=True, kw_only=True, eq=False)
class CameraCalibration:
    """Intrinsics of one camera.

    Attributes:
        frame_id: the camera's optical frame (``cam_left`` ...).
        width, height: image size in pixels.
        K: (3, 3) intrinsic matrix.
        P: (3, 4) projection matrix; for the right camera of a rectified rig P[0, 3] = -fx * baseline.
        R: (3, 3) rectification rotation (identity for rectified images).
        D: distortion coefficients (empty for rectified images).
        distortion_model: ``plumb_bob`` etc., as in foxglove.CameraCalibration.
    """

    frame_id: str
    width: int
    height: int
    K: FloatArray
    P: FloatArray
    R: FloatArray = field(default_factory=lambda: np.eye(3))
    D: FloatArray = field(default_factory=lambda: np.zeros(0))
    distortion_model: str = "plumb_bob"

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ContractError(f"camera {self.frame_id!r} has a non-positive size {self.width}x{self.height}")
        object.__setattr__(self, "K", _as_matrix(self.K, (3, 3), "K"))
        object.__setattr__(self, "P", _as_matrix(self.P, (3, 4), "P"))
        object.__setattr__(self, "R", _as_matrix(self.R, (3, 3), "R"))
        d = np.asarray(self.D, dtype=np.float64).reshape(-1).copy()
        d.setflags(write=False)
        object.__setattr__(self, "D", d)

    @classmethod
    def pinhole(cls, *, frame_id: str, width: int, height: int, fx: float, fy: float | None = None,
                cx: float, cy: float, tx: float = 0.0) -> CameraCalibration:
        """A rectified pinhole camera; ``tx`` is P[0, 3] (``-fx * baseline`` for a right camera)."""
        fy = fx if fy is None else fy
        k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        p = np.hstack([k, np.array([[tx], [0.0], [0.0]])])
        return cls(frame_id=frame_id, width=width, height=height, K=k, P=p)

    @property
    def fx(self) -> float:
        return float(self.P[0, 0])

    @property
    def fy(self) -> float:
        return float(self.P[1, 1])

    @property
    def cx(self) -> float:
        return float(self.P[0, 2])

    @property
    def cy(self) -> float:
        return float(self.P[1, 2])

    def to_foxglove(self, timestamp_ns: int):  # -> foxglove CameraCalibration protobuf
        """The ``foxglove.CameraCalibration`` protobuf message for this camera at ``timestamp_ns``."""
        from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as Pb

        msg = Pb(frame_id=self.frame_id, width=self.width, height=self.height,
                 distortion_model=self.distortion_model)
        msg.timestamp.FromNanoseconds(timestamp_ns)
        msg.D.extend(self.D.tolist())
        msg.K.extend(self.K.reshape(-1).tolist())
        msg.R.extend(self.R.reshape(-1).tolist())
        msg.P.extend(self.P.reshape(-1).tolist())
        return msg

    @classmethod
    def from_foxglove(cls, msg) -> CameraCalibration:  # msg: foxglove CameraCalibration protobuf
        """Build from a decoded ``foxglove.CameraCalibration``; raises ContractError if incomplete."""
        if len(msg.K) != 9 or len(msg.P) != 12:
            raise ContractError(
                f"foxglove.CameraCalibration for {msg.frame_id!r} has {len(msg.K)} K and {len(msg.P)} P "
                "values; 9 and 12 are required")
        r = list(msg.R) if len(msg.R) == 9 else np.eye(3)
        return cls(frame_id=msg.frame_id, width=msg.width, height=msg.height, K=list(msg.K),
                   P=list(msg.P), R=r, D=list(msg.D), distortion_model=msg.distortion_model or "plumb_bob")

    def project(self, points: npt.ArrayLike) -> FloatArray:
        """Project (N, 3) camera-frame points to (N, 2) pixels with P (points must have z > 0)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        homo = np.hstack([pts, np.ones((len(pts), 1))]) @ self.P.T
        return homo[:, :2] / homo[:, 2:3]


@dataclass(frozen=True, kw_only=True, eq=False)
class StereoRig:
    """A rectified stereo pair: ``left`` and ``right`` share K; right.P[0, 3] = -fx * baseline."""

    left: CameraCalibration
    right: CameraCalibration

    def __post_init__(self) -> None:
        if (self.left.width, self.left.height) != (self.right.width, self.right.height):
            raise ContractError(
                f"stereo cameras {self.left.frame_id!r} and {self.right.frame_id!r} differ in size")
        if self.baseline <= 0:
            raise ContractError(
                f"stereo rig {self.left.frame_id!r}/{self.right.frame_id!r} has a non-positive baseline "
                f"{self.baseline:.4f} m (right P[0,3] must be -fx * baseline)")

    @property
    def baseline(self) -> float:
        """Baseline in metres, from the projection matrices: (P_l[0,3] - P_r[0,3]) / fx."""
        return float((self.left.P[0, 3] - self.right.P[0, 3]) / self.right.P[0, 0])

    @property
    def focal_baseline(self) -> float:
        """f * b in pixel-metres: depth Z = focal_baseline / disparity."""
        return self.left.fx * self.baseline
