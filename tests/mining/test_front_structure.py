"""The structure-free pass of the ground-grid proposals: a pedestrian standing at a facade."""

from __future__ import annotations

import numpy as np
import pytest
from front_scene import (  # registered by tests/conftest.py
    best_proposal_iou,
    cloud_frame,
)

from fleetmine.core.camera import CameraCalibration
from fleetmine.mining.frontend.proposals import ProposalConfig
from fleetmine.mining.types import FrameData

W, H, F, CAM_H = 1242, 375, 721.5, 1.65
CALIB = CameraCalibration.pinhole(frame_id="cam_left", width=W, height=H, fx=F, cx=W / 2, cy=H * 0.46)


def _surface(x: tuple[float, float], z: tuple[float, float], height: tuple[float, float], step: float) -> np.ndarray:
    """Camera-frame points on an axis-aligned vertical face (x right, y down, z forward)."""
    xs = np.arange(x[0], x[1] + 1e-9, step) if x[1] > x[0] else np.array([x[0]])
    zs = np.arange(z[0], z[1] + 1e-9, step) if z[1] > z[0] else np.array([z[0]])
    hs = np.arange(height[0], height[1] + 1e-9, step)
    g = np.stack(np.meshgrid(xs, zs, hs, indexing="ij"), -1).reshape(-1, 3)
    return np.stack([g[:, 0], CAM_H - g[:, 2], g[:, 1]], -1)


def _pixels(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    u = np.round(F * points[:, 0] / points[:, 2] + CALIB.cx).astype(int)
    v = np.round(F * points[:, 1] / points[:, 2] + CALIB.cy).astype(int)
    ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    return u[ok], v[ok], points[ok]


@pytest.fixture(scope="module")
def facade_scene() -> tuple[FrameData, np.ndarray]:
    """A 5 m facade along the street at x = 4 m and a pedestrian touching it at 15 m (1 % depth noise)."""
    rng = np.random.default_rng(0)
    facade = _surface((4.0, 4.0), (8.0, 32.0), (0.0, 5.0), 0.02)
    person = np.vstack([_surface((3.5, 3.95), (15.0, 15.0), (0.0, 1.8), 0.01),
                        _surface((3.5, 3.5), (15.0, 15.45), (0.0, 1.8), 0.01)])
    cloud = np.full((H, W, 3), np.nan, np.float32)
    for part in (facade, person):  # the nearer surface is splatted last
        noisy = part.copy()
        noisy[:, 2] *= 1 + rng.normal(0.0, 0.01, len(part))
        u, v, q = _pixels(noisy)
        order = np.argsort(-q[:, 2])
        cloud[v[order], u[order]] = q[order]
    u, v, _ = _pixels(person)
    box = np.array([[u.min(), v.min(), u.max() + 1, v.max() + 1]], float)
    frame = cloud_frame(cloud, CALIB, CAM_H)
    return frame, box




def test_a_pedestrian_at_a_facade_gets_its_own_proposal(facade_scene) -> None:
    frame, person = facade_scene
    base = dict(scales=(0.25, 1.0), quickshift=False)
    assert best_proposal_iou(frame, person, ProposalConfig(**base)) < 0.2  # one blob with the facade at every scale
    assert best_proposal_iou(frame, person, ProposalConfig(**base, structure_height_m=2.0, structure_fraction=0.05)) > 0.7


def test_the_structure_pass_keeps_free_standing_objects(facade_scene) -> None:
    """An object taller than the structure height still gets its proposal from the normal passes."""
    frame, _ = facade_scene
    pole = _surface((-3.0, -2.8), (12.0, 12.0), (0.0, 4.0), 0.01)
    cloud = frame.points.copy()
    u, v, q = _pixels(pole)
    cloud[v, u] = q
    with_pole = FrameData(index=0, timestamp_ns=0, camera="cam_left", calibration=CALIB, image=frame.image,
                          depth=cloud[..., 2].copy(), points=cloud, ground=frame.ground, baseline=0.54)
    box = np.array([[u.min(), v.min(), u.max() + 1, v.max() + 1]], float)
    base = dict(scales=(0.25, 1.0), quickshift=False)
    without = best_proposal_iou(with_pole, box, ProposalConfig(**base))
    assert without > 0.5
    assert best_proposal_iou(with_pole, box, ProposalConfig(**base, structure_height_m=2.0, structure_fraction=0.05)) >= without
