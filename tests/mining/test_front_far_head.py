"""Issue 12 far range: the learned far-proposal head (fleetmine.mining.frontend.far_head) and its
training (fleetmine.mining.train_far_head): decoding, targets, the horizon band, the box-to-pixels
step, checkpoint errors, and a short training run whose checkpoint the head loads."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.errors import MiningError
from fleetmine.mining.frontend.depth import point_cloud
from fleetmine.mining.frontend.far_head import (
    DEFAULT_FAR_HEAD,
    STRIDE,
    FarHead,
    FarHeadConfig,
    band_rows,
    build_far_head,
    decode,
    head_input,
    horizon_row,
)
from fleetmine.mining.train_far_head import FarSample, HeadTrainConfig, evaluate, focal_loss, targets, train
from fleetmine.mining.types import FrameData, GroundPlane

torch = pytest.importorskip("torch")

H, W, FX = 160, 320, 400.0


def _frame(depth: np.ndarray, *, pitch_rows: float = 0.0) -> FrameData:
    """A stereo frame with a level ground plane 1.6 m below the camera, tilted so that the horizon
    lies ``pitch_rows`` rows above the principal row."""
    calibration = CameraCalibration.pinhole(frame_id="cam", width=W, height=H, fx=FX, cx=W / 2, cy=H / 2)
    t = pitch_rows / FX  # normal (0, -1, t) normalised: horizon row cy - (t / -1) fy ... = cy - pitch_rows
    n = np.array([0.0, -1.0, -t]) / np.hypot(1.0, t)
    return FrameData(index=0, timestamp_ns=0, camera="cam", calibration=calibration,
                     image=np.full((H, W, 3), 100, np.uint8), depth=depth, points=point_cloud(depth, calibration),
                     ground=GroundPlane(normal=n, offset=1.6 / np.hypot(1.0, t)), baseline=0.5)


def test_horizon_row_follows_the_ground_plane():
    depth = np.full((H, W), np.nan, np.float32)
    assert horizon_row(_frame(depth)) == pytest.approx(H / 2)
    assert horizon_row(_frame(depth, pitch_rows=12.0)) == pytest.approx(H / 2 - 12.0)
    r0, r1 = band_rows(_frame(depth, pitch_rows=12.0), FarHeadConfig(band_above=0.1, band_below=0.05))
    assert r0 == int(np.floor(H / 2 - 12 - 40)) and (r1 - r0) % STRIDE == 0 and r1 <= H / 2 - 12 + 20


def test_head_input_channels():
    depth = np.full((H, W), np.nan, np.float32)
    depth[50:60, 100:110] = 40.0
    frame = _frame(depth)
    x = head_input(frame, (40, 80))
    assert x.shape == (6, 40, W) and x.dtype == np.float32
    assert x[3, 10:20, 100:110] == pytest.approx(10 / 40) and x[5, 10:20, 100:110].all()
    assert (x[3:, 0:10] == 0).all()  # no depth: inverse depth, height and the flag are 0
    # height above the 1.6 m-deep ground of a point at image row y, depth 40 m: 1.6 - (y - cy) z / f
    y = 55
    assert x[4, y - 40, 105] == pytest.approx((1.6 - (y - H / 2) * 40 / FX) / 2, abs=1e-3)


def test_decode_peaks_sizes_offsets_and_limits():
    out = np.full((5, 10, 20), -9.0, np.float32)
    out[1:3] = np.log(8.0)
    out[3:5] = 0.0
    out[0, 4, 5] = 3.0     # p 0.95
    out[0, 4, 6] = 2.0     # beside it, lower: not a local maximum
    out[0, 7, 15] = 0.0    # p 0.5
    out[1, 7, 15], out[2, 7, 15] = np.log(20.0), np.log(10.0)
    out[3, 7, 15], out[4, 7, 15] = 0.25, -0.25
    boxes, scores = decode(out, min_score=0.3, limit=10)
    assert len(boxes) == 2 and scores[0] > scores[1]
    cx, cy = (5.5) * STRIDE, 4.5 * STRIDE
    assert boxes[0].tolist() == pytest.approx([cx - 4, cy - 4, cx + 4, cy + 4])
    cx, cy = (15.75) * STRIDE, 7.25 * STRIDE
    assert boxes[1].tolist() == pytest.approx([cx - 10, cy - 5, cx + 10, cy + 5])
    assert len(decode(out, min_score=0.6, limit=10)[0]) == 1
    assert len(decode(out, min_score=0.3, limit=1)[0]) == 1


def _sample() -> FarSample:
    return FarSample(x=np.zeros((6, 32, 64), np.float16),
                     boxes=np.array([[10, 4, 24, 20]], np.float32), ignore=np.array([[40, 0, 64, 32]], np.float32),
                     distance=np.array([40.0], np.float32))


def test_targets_peak_regression_ignore_and_flip():
    heat, weight, reg, mask = targets(_sample(), 0, 64, False)
    assert heat.shape == (8, 16) and heat.max() == 1.0
    iy, ix = np.unravel_index(np.argmax(heat), heat.shape)
    assert (iy, ix) == (3, 4) and mask[3, 4] == 1 and mask.sum() == 1
    assert reg[:2, 3, 4] == pytest.approx(np.log([14.0, 16.0])) and reg[2:, 3, 4] == pytest.approx([-0.25, -0.5])
    assert (weight[:, 10:] == 0).all() and (weight[:, :10] == 1).all()  # the ignored box's cells
    heat_f, weight_f, _, mask_f = targets(_sample(), 0, 64, True)
    assert np.array_equal(heat_f, heat[:, ::-1]) and np.array_equal(weight_f, weight[:, ::-1])
    shifted, *_ = targets(_sample(), 8, 32, False)  # a crop from column 8: the peak moves 2 cells left
    assert np.unravel_index(np.argmax(shifted), shifted.shape) == (3, 2)


def test_focal_loss_rewards_peaks_at_the_centres():
    heat, weight, _, _ = (torch.from_numpy(a)[None] for a in targets(_sample(), 0, 64, False))
    good = torch.where(heat >= 1.0, 4.0, -4.0)
    bad = torch.where(heat >= 1.0, -4.0, 4.0)
    assert focal_loss(good, heat, weight) < 0.1 < focal_loss(bad, heat, weight)
    ignored = torch.full_like(heat, -4.0)
    ignored[..., 10:] = 4.0  # confident peaks in the ignored box cost nothing
    assert focal_loss(ignored, heat, weight) == pytest.approx(focal_loss(torch.full_like(heat, -4.0), heat, weight).item())
    assert focal_loss(ignored, heat, weight) < focal_loss(ignored, heat, torch.ones_like(weight))


def test_pixel_sets_keep_the_box_depth_and_the_range():
    depth = np.full((H, W), np.nan, np.float32)
    depth[40:70, 100:140] = 60.0       # background at 60 m
    depth[50:70, 110:125] = 40.0       # the object at 40 m
    frame = _frame(depth)
    head = object.__new__(FarHead)     # the box-to-pixels step needs no weights
    head.config = FarHeadConfig(min_depth_m=25.0, max_depth_m=70.0, min_pixels=10)
    boxes = np.array([[108, 48, 127, 70], [0, 0, 30, 30], [101, 41, 139, 48]], np.float32)
    pixels, masks, kept = head.pixel_sets(frame, boxes)
    assert kept == [0, 2]              # the second box has no depth
    ys, xs = np.divmod(pixels[0], W)
    assert (depth[ys, xs] == 40.0).all() and len(pixels[0]) == 20 * 15
    assert masks is None                # "depth": the masks are built from the pixels
    head.config = replace(head.config, mask="box", max_depth_m=50.0)
    pixels, masks, kept = head.pixel_sets(frame, boxes)
    assert kept == [0] and masks[0].box == (108, 48, 127, 70)  # 60 m is beyond max_depth_m


def test_config_and_checkpoint_errors(tmp_path):
    with pytest.raises(MiningError, match="mask"):
        FarHeadConfig(mask="ellipse")
    with pytest.raises(MiningError, match="min_score"):
        FarHeadConfig(min_score=1.5)
    missing = tmp_path / "none.pt"
    with pytest.raises(MiningError, match="none.pt"):
        FarHead(FarHeadConfig(enabled=True, weights=str(missing)))
    other = tmp_path / "other.pt"
    torch.save({"state_dict": {}, "kind": "crop_cnn"}, other)
    with pytest.raises(MiningError, match="not a far-head checkpoint"):
        FarHead(FarHeadConfig(enabled=True, weights=str(other)))


def test_packaged_weights_load_and_say_what_they_scored():
    head = FarHead(FarHeadConfig(enabled=True))
    assert DEFAULT_FAR_HEAD.is_file()
    assert head.meta["held_out"]["recall_30_60"] > 0.3  # held-out synthetic drives, printed by training
    depth = np.full((H, W), 40.0, np.float32)
    boxes, scores = head.boxes(_frame(depth))
    assert boxes.shape[1] == 4 and len(boxes) == len(scores) and (scores >= head.config.min_score).all()
    assert head.boxes(replace(_frame(depth), baseline=0.0))[0].shape == (0, 4)  # sensor depth: none


def _learnable(n: int, rng: np.random.Generator) -> list[FarSample]:
    """Bright squares (the objects) on a dark noisy background, with their inverse depth."""
    out = []
    for _ in range(n):
        x = rng.normal(-0.8, 0.05, (6, 32, 128)).astype(np.float32)
        boxes = []
        for _ in range(2):
            x0, y0 = int(rng.integers(0, 110)), int(rng.integers(0, 20))
            x[:3, y0:y0 + 12, x0:x0 + 12] = 0.9
            x[3, y0:y0 + 12, x0:x0 + 12] = 0.25
            boxes.append([x0, y0, x0 + 12, y0 + 12])
        out.append(FarSample(x=x.astype(np.float16), boxes=np.array(boxes, np.float32),
                             ignore=np.zeros((0, 4), np.float32), distance=np.full(2, 40.0, np.float32)))
    return out


def test_training_learns_and_the_head_loads_its_checkpoint(tmp_path):
    rng = np.random.default_rng(3)
    data, held = _learnable(24, rng), _learnable(8, rng)
    config = HeadTrainConfig(out=tmp_path / "head.pt", steps=150, batch_size=4, crop_width=128, threads=1, lr=5e-3)
    untrained = evaluate(build_far_head(), held, config)
    checkpoint = train(data, held, config)
    assert untrained["recall_30_60"] < 0.2 and checkpoint["held_out"]["recall_30_60"] >= 0.6
    assert not (tmp_path / "head.pt.partial").exists()
    head = FarHead(FarHeadConfig(enabled=True, weights=str(tmp_path / "head.pt")))
    assert head.meta["held_out"] == checkpoint["held_out"]


class _BoxesHead(FarHead):
    """The head's box-to-proposal path with fixed boxes instead of the network's."""

    def __init__(self, config: FarHeadConfig, boxes: np.ndarray) -> None:
        self.config, self._boxes, self.calls = config, boxes, 0

    def boxes(self, frame):
        self.calls += 1
        return self._boxes, np.full(len(self._boxes), 0.8, np.float32)


def _two_cars_frame():
    """Two cars side by side at 42 m on a level ground 1.65 m below the camera (KITTI focal length):
    one disparity region, so a disparity proposal covers both."""
    import front_scene as fs  # registered by tests/conftest.py

    rig = fs.rig(width=1242, height=375, f=721.5377)
    _, _, depth, ids = fs.render(rig, [fs.Box(x=-0.9, z=42.0, w=1.8, h=1.5, l=4.0),
                                       fs.Box(x=0.9, z=42.0, w=1.8, h=1.5, l=4.0)])
    depth = np.where(depth < 80, depth, np.nan).astype(np.float32)
    data = FrameData(index=0, timestamp_ns=0, camera="cam_left", calibration=rig.left,
                     image=np.zeros((375, 1242, 3), np.uint8), depth=depth, points=point_cloud(depth, rig.left),
                     ground=GroundPlane(normal=np.array([0.0, -1.0, 0.0]), offset=1.65), baseline=0.54)
    from fleetmine.mining.types import Mask

    return data, [Mask.from_full(ids == k).box for k in (1, 2)]


def test_learned_boxes_become_proposals_beside_a_region_that_joins_them():
    from fleetmine.core.geometry import box_iou_matrix
    from fleetmine.mining.frontend.far_proposals import FarProposalConfig, WithFarProposals

    data, truth = _two_cars_frame()

    class _Empty:
        name = "none"

        def propose(self, frame):
            return []

    far = FarProposalConfig(enabled=True, min_depth_m=20.0)
    plain = WithFarProposals(_Empty(), far)
    joined = plain.propose(data)
    assert box_iou_matrix(np.array(truth, float), np.array([o.box for o in joined], float)).max(axis=1).max() < 0.5
    head = _BoxesHead(FarHeadConfig(enabled=True), np.array(truth, np.float32))
    learned = WithFarProposals(_Empty(), far)
    learned.head = head
    out = learned.propose(data)
    iou = box_iou_matrix(np.array(truth, float), np.array([o.box for o in out], float))
    assert (iou.max(axis=1) > 0.8).all() and len(out) == len(joined) + 2
    assert all(abs(o.position[2] - 42.0) < 3.0 for o in out if o not in joined)
    # boxes found ahead (the front end's background thread) are used instead of running the head again
    data.prepared.update(learned.prepare(data))
    calls = head.calls
    assert len(learned.propose(data)) == len(out) and head.calls == calls
    # a learned box that an existing proposal already covers (mask IoU > dedupe_iou) is dropped
    head._boxes = np.array([joined[0].box], np.float32)
    assert len(learned.propose(replace(data, prepared={}))) == len(joined)


def test_box_depth_masks_leave_out_pixels_at_another_depth():
    depth = np.full((H, W), np.nan, np.float32)
    depth[40:70, 100:140] = 60.0       # background at 60 m
    depth[50:70, 110:125] = 40.0       # the object at 40 m, part of it without depth
    depth[55:60, 112:120] = np.nan
    head = object.__new__(FarHead)
    head.config = FarHeadConfig(min_depth_m=25.0, max_depth_m=70.0, min_pixels=10, mask="box-depth")
    _, masks, kept = head.pixel_sets(_frame(depth), np.array([[105, 45, 127, 70]], np.float32))
    assert kept == [0]
    m = masks[0]
    assert m.box == (110, 50, 125, 70)  # the 60 m pixels around it are not the object's
    assert m.area == 20 * 15            # the pixels without depth inside it are


@pytest.mark.slow
def test_the_packaged_head_recovers_far_objects_on_a_robotcar_tuning_drive(tmp_path) -> None:
    """RobotCar tuning seed 6 (12 full-size frames): with the packaged far head (``[frontend.far_head]``)
    far more objects at >= 30 m are tracked than without it (measured 2 -> 7 of 20: known 2 -> 5 / 14,
    unknown 0 -> 2 / 6; the test allows one object less), and none < 30 m is lost (3 / 4, 3 / 3)."""
    from tests.mining.drives import recall_on_and_off

    recall = recall_on_and_off(tmp_path, kind="robotcar", seed=6, frames=12,
                               off_toml="[frontend.far_head]\nenabled = false\n", distance_split=30.0)
    on, off = recall["on"], recall["off"]
    far = [sum(r[g][0] for g in ("known_far", "unknown_far")) for r in (off, on)]
    assert far[1] >= far[0] + 4, (off, on)
    assert on["known_near"][0] >= off["known_near"][0] and on["unknown_near"][0] >= off["unknown_near"][0]
