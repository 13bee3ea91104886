"""A tiny ray-cast stereo scene for the front-end tests: a textured ground plane and textured
axis-aligned boxes, seen by a rectified KITTI-like pair (camera ``height`` m above the road,
KITTI axes). Independent of fleetmine.samples so depth/ground/proposal tests stay self-contained.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fleetmine.core.camera import CameraCalibration, StereoRig
from fleetmine.core.frames import Image, StereoFrame
from fleetmine.core.geometry import box_iou_matrix
from fleetmine.mining.frontend.proposals import GroundGridProposals, ProposalConfig
from fleetmine.mining.types import FrameData, GroundPlane


@dataclass(frozen=True)
class Box:
    x: float       # centre, lateral
    z: float       # centre, depth
    w: float       # size x
    h: float       # height
    l: float  # noqa: E741 - size z (KITTI's h, w, l)


def _texture(a: np.ndarray, b: np.ndarray, seed: int, cell: float) -> np.ndarray:
    a, b = np.nan_to_num(a, posinf=0.0, neginf=0.0), np.nan_to_num(b, posinf=0.0, neginf=0.0)
    ia, ib = np.floor(a / cell).astype(np.int64), np.floor(b / cell).astype(np.int64)
    v = (ia * 73856093) ^ (ib * 19349663) ^ (seed * 83492791)
    v = (v ^ (v >> 13)) * 1274126177
    return ((v >> 8) & 255).astype(np.float32)


def rig(width: int = 620, height: int = 188, f: float = 360.0, baseline: float = 0.54) -> StereoRig:
    left = CameraCalibration.pinhole(frame_id="cam_left", width=width, height=height, fx=f, cx=width / 2, cy=height * 0.46)
    right = CameraCalibration.pinhole(frame_id="cam_right", width=width, height=height, fx=f, cx=width / 2,
                                      cy=height * 0.46, tx=-f * baseline)
    return StereoRig(left=left, right=right)


def render(stereo: StereoRig, boxes: list[Box], *, cam_height: float = 1.65, origin_x: float = 0.0,
           origin_z: float = 0.0, seed: int = 0):
    """(left, right, depth_left, ids_left) for cameras at lateral ``origin_x``, forward ``origin_z``."""
    out = []
    for shift in (0.0, stereo.baseline):
        out.append(_render_one(stereo.left, boxes, cam_height, origin_x + shift, origin_z, seed))
    (left, depth, ids), (right, _, _) = out
    return left, right, depth, ids


def _render_one(cal: CameraCalibration, boxes: list[Box], hcam: float, ox: float, oz: float, seed: int):
    with np.errstate(all="ignore"):
        return _cast(cal, boxes, hcam, ox, oz, seed)


def _cast(cal: CameraCalibration, boxes: list[Box], hcam: float, ox: float, oz: float, seed: int):
    v, u = np.mgrid[0:cal.height, 0:cal.width].astype(np.float64)
    dx, dy = (u - cal.cx) / cal.fx, (v - cal.cy) / cal.fy
    t = np.full(u.shape, np.inf)
    ids = np.zeros(u.shape, np.int32)
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = np.where(dy > 1e-6, hcam / dy, np.inf)
    t = np.minimum(t, tg)
    colour = _texture(ox + dx * tg, oz + tg, seed, 0.08)
    for k, b in enumerate(boxes, start=1):
        lo = np.array([b.x - b.w / 2 - ox, hcam - b.h, b.z - b.l / 2 - oz])
        hi = np.array([b.x + b.w / 2 - ox, hcam, b.z + b.l / 2 - oz])
        with np.errstate(divide="ignore", invalid="ignore"):
            t0s, t1s = [], []
            for d, a0, a1 in ((dx, lo[0], hi[0]), (dy, lo[1], hi[1]), (np.ones_like(dx), lo[2], hi[2])):
                ta, tb = a0 / d, a1 / d
                t0s.append(np.minimum(ta, tb))
                t1s.append(np.maximum(ta, tb))
        tn, tf = np.nanmax(np.stack(t0s), axis=0), np.nanmin(np.stack(t1s), axis=0)
        hit = (tn <= tf) & (tn > 0) & (tn < t)
        px, py, pz = dx * tn + ox, dy * tn, tn + oz
        tex = _texture(px + pz, py, seed + k, 0.06) * 0.6 + 60 + 15 * k
        t = np.where(hit, tn, t)
        colour = np.where(hit, tex, colour)
        ids = np.where(hit, k, ids)
    colour = np.where(np.isinf(t), 200.0, colour)
    rgb = np.clip(np.stack([colour, colour * 0.9 + 10, colour * 0.8 + 20], axis=-1), 0, 255).astype(np.uint8)
    depth = np.where(np.isinf(t), np.nan, t).astype(np.float32)
    return rgb, depth, ids


def stereo_frame(stereo: StereoRig, left: np.ndarray, right: np.ndarray, t_ns: int = 0) -> StereoFrame:
    return StereoFrame(log_time_ns=t_ns, rig=stereo,
                       left=Image.from_array(left, camera="cam_left", log_time_ns=t_ns, encoding="rgb8"),
                       right=Image.from_array(right, camera="cam_right", log_time_ns=t_ns, encoding="rgb8"))


STREET = [Box(x=-3.0, z=12.0, w=1.8, h=1.5, l=4.2), Box(x=2.5, z=18.0, w=0.6, h=1.8, l=0.6),
          Box(x=0.5, z=25.0, w=2.0, h=2.8, l=6.0), Box(x=-6.0, z=8.0, w=0.4, h=0.8, l=0.4)]


def cloud_frame(cloud: np.ndarray, calibration: CameraCalibration, cam_height: float) -> FrameData:
    """A stereo FrameData from an (H, W, 3) camera-frame point cloud (NaN = no depth), a black image and
    the flat ground ``cam_height`` m below the camera."""
    h, w = cloud.shape[:2]
    return FrameData(index=0, timestamp_ns=0, camera="cam_left", calibration=calibration,
                     image=np.zeros((h, w, 3), np.uint8), depth=cloud[..., 2].copy(), points=cloud,
                     ground=GroundPlane(normal=np.array([0.0, -1.0, 0.0]), offset=cam_height), baseline=0.54)


def best_proposal_iou(frame: FrameData, box: np.ndarray, config: ProposalConfig) -> float:
    """The best box IoU of ``box`` (1 x 4) among the ground-grid proposals of ``frame``."""
    observations = GroundGridProposals(config).propose(frame)
    boxes = np.array([o.box for o in observations], float).reshape(-1, 4)
    return float(box_iou_matrix(box, boxes)[0].max()) if len(boxes) else 0.0


class FixedProposals:
    """A proposal generator that returns the same observations for every frame (the front end's
    ``generator`` slot, or the inner generator of ``WithFarProposals``)."""

    name = "fixed"

    def __init__(self, observations):
        self.observations = observations

    def propose(self, frame):
        return list(self.observations)
