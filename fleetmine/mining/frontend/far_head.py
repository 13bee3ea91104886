"""Learned far-range proposals: a small fully convolutional objectness head on image + stereo depth.

Beyond ~30 m the disparity-region proposals (``far_proposals.py``) miss objects for two reasons
that disparity alone cannot fix (``benchmarks/mining_far_proposal_shapes.py``, tuning seeds): the
best region is too wide (parked cars side by side are one disparity region) or there is no region
(SGBM leaves half of a far car's pixels without depth, or the region breaks up). The image still
shows each object. This step runs a CenterNet-style head (Zhou et al., "Objects as Points") on a
band of rows around the horizon:

1. input (``head_input``): RGB, inverse depth (10 / z, 0 where invalid), height above the (local)
   ground and a depth-valid flag, on the rows from ``band_above`` x fy above the horizon (the
   ground plane's vanishing row) to ``band_below`` x fy below it;
2. the head (``build_far_head``, 9.9 k parameters at width 32) gives at a stride of 4 an object-centre heat
   map, the box's log width and height and the centre's sub-cell offset;
3. local maxima with score >= ``min_score`` are boxes (``decode``); at most ``max_per_frame``;
4. a box becomes a proposal from its pixels with depth: those within ``depth_tol`` (relative) of
   the box's central median depth; the box must lie at ``min_depth_m`` .. ``max_depth_m`` and keep
   >= ``min_pixels`` such pixels; its mask is those pixels closed by ``close_px``, the box itself
   (``mask = "box"``: SGBM leaves most of a far object without depth) or the box without its pixels
   at another depth (``mask = "box-depth"``);
5. the observations go through the same geometric checks (``ObservationBuilder``); those whose mask
   overlaps an existing proposal's by mask IoU > ``dedupe_iou`` are dropped, and the rest get the
   head's score scaled by ``score_scale`` as objectness.

Near boxes (``near_min_depth_m`` > 0): a box whose depth lies from ``near_min_depth_m`` up to
``min_depth_m`` is a proposal too, for objects glued to a neighbour at their own depth (a pedestrian
beside a wall or a car, a cone or a hydrant at a truck's side), where the ground grid's proposal
holds both and depth cannot split them. Such an observation (``near_boxes``) must score >=
``near_min_score``, be <= ``near_max_width_m`` wide at its depth (when > 0), lie with half its box
or more in no existing proposal that a head box matches (box IoU >= ``near_confirm_iou``: the head
sees that proposal as one object, so a smaller box inside it is a part), and overlap every existing
proposal by mask IoU <= ``near_dedupe_iou``.

The packaged weights (``weights/far_head.pt``) are trained on the project's own synthetic drives
(``fleetmine.mining.train_far_head``; seeds 200-223, none that a benchmark or test evaluates on),
category-agnostic: every visible object is a positive, whatever its class. Stereo frames only.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import MiningError
from fleetmine.mining.frontend.ground import heights_above_ground
from fleetmine.mining.types import FrameData, Mask

__all__ = ["DEFAULT_FAR_HEAD", "FarHead", "FarHeadConfig", "IN_CHANNELS", "STRIDE", "band_rows", "build_far_head",
           "decode", "head_input", "horizon_row"]

DEFAULT_FAR_HEAD = Path(__file__).parent.parent / "weights" / "far_head.pt"
IN_CHANNELS = 6  # R, G, B, inverse depth, height above ground, depth valid
STRIDE = 4
MASKS = ("depth", "box", "box-depth")
FloatArray = npt.NDArray[np.float32]


@dataclass(frozen=True, kw_only=True)
class FarHeadConfig:
    """Learned far-range proposals (module docstring); lengths in metres. The head runs inside the far
    proposals (``WithFarProposals``), so it needs ``[frontend.far_proposals] enabled`` too."""

    enabled: bool = False
    weights: str = ""                   # checkpoint path; "" = the packaged weights/far_head.pt
    band_above: float = 0.12            # rows above the horizon, x fy
    band_below: float = 0.09            # rows below the horizon, x fy
    min_score: float = 0.3              # heat-map peak that is a box
    max_per_frame: int = 24
    min_depth_m: float = 25.0
    max_depth_m: float = 70.0
    depth_tol: float = 0.12             # pixels within this fraction of the box's median depth belong to it
    min_pixels: int = 12
    mask: str = "depth"                 # "depth": the box's pixels at its depth; "box": the whole box; "box-depth":
                                        # the box without its pixels at another depth (background, neighbours)
    close_px: int = 2
    dedupe_iou: float = 0.5             # against the proposals already made
    score_scale: float = 1.0            # objectness = head score x this
    threads: int = 1
    near_min_depth_m: float = 0.0       # > 0: boxes from this depth up to min_depth_m too (module docstring) ...
    near_min_score: float = 0.0         # ... with at least this objectness,
    near_max_width_m: float = 0.0       # ... at most this wide at their depth (0: any width),
    near_confirm_iou: float = 0.0       # ... in no proposal that a head box matches by box IoU >= this (0: off)
    near_dedupe_iou: float = 0.4        # ... and overlapping every existing proposal by mask IoU <= this

    def __post_init__(self) -> None:
        if self.mask not in MASKS:
            raise MiningError(f"[frontend.far_head] mask must be one of {MASKS}, not {self.mask!r}.")
        if not 0 < self.min_score < 1:
            raise MiningError(f"[frontend.far_head] min_score must lie in (0, 1), not {self.min_score}.")
        if self.band_above <= 0 or self.band_below <= 0:
            raise MiningError("[frontend.far_head] band_above and band_below must be > 0.")
        if not 0 <= self.near_min_depth_m <= self.min_depth_m:
            raise MiningError(f"[frontend.far_head] near_min_depth_m must lie in [0, min_depth_m = {self.min_depth_m}] "
                              f"(0 = no near boxes), not {self.near_min_depth_m}.")
        if self.near_max_width_m < 0 or not 0 <= self.near_confirm_iou <= 1 or not 0 <= self.near_dedupe_iou <= 1:
            raise MiningError("[frontend.far_head] near_max_width_m must be >= 0, near_confirm_iou and near_dedupe_iou "
                              f"in [0, 1]; got {self.near_max_width_m}, {self.near_confirm_iou}, {self.near_dedupe_iou}.")


def build_far_head(width: int = 32):
    """The head: two stride-2 3x3 stems (12 and ``width`` channels: stride 4), four residual
    depthwise-separable 3x3 blocks at stride 4 (dilations 1, 2, 4, 8: a receptive field of ~130 px)
    and a 1x1 output of five maps (centre logit, log box width and height, centre offset)."""
    import torch
    from torch import nn

    class Separable(nn.Module):
        def __init__(self, channels: int, dilation: int) -> None:
            super().__init__()
            self.f = nn.Sequential(nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation,
                                             groups=channels, bias=False),
                                   nn.Conv2d(channels, channels, 1, bias=False), nn.BatchNorm2d(channels),
                                   nn.ReLU(inplace=True))

        def forward(self, x):
            return x + self.f(x)

    def stem(cin: int, cout: int) -> list[nn.Module]:
        return [nn.Conv2d(cin, cout, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]

    model = nn.Sequential(*stem(IN_CHANNELS, 12), *stem(12, width), *(Separable(width, d) for d in (1, 2, 4, 8)),
                          nn.Conv2d(width, 5, 1))
    with torch.no_grad():  # centre logits start at p = 0.01 (focal-loss initialisation)
        model[-1].bias[0] = -4.6
    return model


def horizon_row(frame: FrameData) -> float:
    """The image row of the ground plane's vanishing line at the image centre (cy without a plane)."""
    c = frame.calibration
    if frame.ground is None or abs(frame.ground.normal[1]) < 1e-6:
        return float(c.cy)
    n = frame.ground.normal
    return float(c.cy - n[2] * c.fy / n[1])


def band_rows(frame: FrameData, config: FarHeadConfig) -> tuple[int, int]:
    """(r0, r1): the rows the head looks at, r1 - r0 a multiple of ``STRIDE``."""
    h = frame.depth.shape[0]
    horizon, fy = horizon_row(frame), frame.calibration.fy
    r0 = int(np.clip(np.floor(horizon - config.band_above * fy), 0, h))
    r1 = int(np.clip(np.ceil(horizon + config.band_below * fy), r0, h))
    r1 = r0 + (r1 - r0) // STRIDE * STRIDE
    return r0, r1


def head_input(frame: FrameData, rows: tuple[int, int]) -> FloatArray:
    """(IN_CHANNELS, r1 - r0, W) float32 input of the rows ``rows``, columns cut to a multiple of STRIDE."""
    r0, r1 = rows
    w = frame.depth.shape[1] // STRIDE * STRIDE
    image = frame.image[r0:r1, :w]
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    depth = frame.depth[r0:r1, :w]
    valid = np.isfinite(depth) & (depth > 0)
    inv = np.where(valid, 10.0 / np.where(valid, depth, 1.0), 0.0).clip(0, 2)
    height = np.zeros(depth.shape, np.float32)
    if frame.ground is not None:
        pts = frame.points[r0:r1, :w].reshape(-1, 3)
        height = heights_above_ground(pts, frame.ground, frame.ground_map).reshape(depth.shape)
    height = np.where(valid, height, 0.0).clip(-1, 5) / 2.0
    x = np.empty((IN_CHANNELS, r1 - r0, w), np.float32)
    x[:3] = image.transpose(2, 0, 1) / 127.5 - 1.0
    x[3], x[4], x[5] = inv, height, valid
    return x


def decode(output: FloatArray, *, min_score: float, limit: int) -> tuple[FloatArray, FloatArray]:
    """Boxes (N, 4) x0, y0, x1, y1 in input pixels and scores (N,) from the head's (5, h, w) output:
    3x3 local maxima of the centre map with score >= ``min_score``, best first, at most ``limit``."""
    heat = 1.0 / (1.0 + np.exp(-output[0]))
    peaks = (heat >= min_score) & (heat >= cv2.dilate(heat, np.ones((3, 3), np.uint8)))
    ys, xs = np.nonzero(peaks)
    scores = heat[ys, xs]
    order = np.argsort(-scores, kind="stable")[:limit]
    ys, xs, scores = ys[order], xs[order], scores[order]
    w, h = np.exp(output[1, ys, xs]), np.exp(output[2, ys, xs])
    cx, cy = (xs + 0.5 + output[3, ys, xs]) * STRIDE, (ys + 0.5 + output[4, ys, xs]) * STRIDE
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1).astype(np.float32)
    return boxes.reshape(-1, 4), scores.astype(np.float32)


class FarHead:
    """The head with its weights: ``boxes(frame)`` gives boxes in image pixels and scores, and
    ``pixel_sets(frame, boxes)`` the proposals' pixels and masks (module docstring, step 4)."""

    def __init__(self, config: FarHeadConfig) -> None:
        import torch

        from fleetmine.mining.frontend.checkpoints import read_checkpoint

        self.config = config
        path = Path(config.weights) if config.weights else DEFAULT_FAR_HEAD
        data = read_checkpoint(path, error=MiningError, what="far-head weights file ([frontend.far_head] weights)")
        if data.get("kind") != "far_head" or "state_dict" not in data:
            raise MiningError(f"the far-head weights file {str(path)!r} is not a far-head checkpoint "
                              f"(kind {data.get('kind')!r}); train one with tools/train_far_head.py.")
        self.model = build_far_head(int(data.get("width", 32)))
        try:
            self.model.load_state_dict(data["state_dict"])
        except RuntimeError as err:
            raise MiningError(f"the far-head weights file {str(path)!r} does not fit the head: {err}") from err
        self.model.eval()
        self.meta = {k: v for k, v in data.items() if k != "state_dict"}
        self._torch = torch

    def boxes(self, frame: FrameData) -> tuple[FloatArray, FloatArray]:
        """Boxes (N, 4) in image pixels and their scores; none for sensor depth or a narrow band."""
        c = self.config
        if frame.baseline <= 0 or c.max_per_frame == 0:
            return np.zeros((0, 4), np.float32), np.zeros(0, np.float32)
        r0, r1 = band_rows(frame, c)
        if r1 - r0 < 4 * STRIDE:
            return np.zeros((0, 4), np.float32), np.zeros(0, np.float32)
        torch = self._torch
        x = torch.from_numpy(head_input(frame, (r0, r1)))[None]
        previous = torch.get_num_threads()
        torch.set_num_threads(c.threads)
        try:
            with torch.inference_mode():
                out = self.model(x)[0].numpy()
        finally:
            torch.set_num_threads(previous)
        boxes, scores = decode(out, min_score=c.min_score, limit=c.max_per_frame)
        boxes[:, [1, 3]] += r0
        return boxes, scores

    def pixel_sets(self, frame: FrameData, boxes: FloatArray
                   ) -> tuple[list[npt.NDArray[np.intp]], list[Mask] | None, list[int]]:
        """Per kept box (their indices, third): flat pixel indices with depth at the box's depth
        and its mask; no masks (None) with ``mask = "depth"``, where they are built from the pixels."""
        c = self.config
        height, width = frame.depth.shape
        pixel_sets, masks, kept = [], [], []
        for i, (x0, y0, x1, y1) in enumerate(boxes):
            a0, b0 = int(np.clip(np.floor(x0), 0, width)), int(np.clip(np.floor(y0), 0, height))
            a1, b1 = int(np.clip(np.ceil(x1), 0, width)), int(np.clip(np.ceil(y1), 0, height))
            if a1 - a0 < 2 or b1 - b0 < 2:
                continue
            depth = frame.depth[b0:b1, a0:a1]
            bh, bw = depth.shape
            centre = depth[bh // 4: bh - bh // 4, bw // 4: bw - bw // 4]
            centre = centre[np.isfinite(centre)]
            if len(centre) < 3:
                continue
            z = float(np.median(centre))
            if not (c.near_min_depth_m or c.min_depth_m) <= z <= c.max_depth_m:
                continue
            near = np.isfinite(depth) & (np.abs(depth - z) <= c.depth_tol * z)
            if np.count_nonzero(near) < max(c.min_pixels, 1):
                continue
            ys, xs = np.nonzero(near)
            pixel_sets.append(((ys + b0) * width + xs + a0).astype(np.intp))
            if c.mask != "depth":
                crop = np.ones((b1 - b0, a1 - a0), bool) if c.mask == "box" else ~(np.isfinite(depth) & ~near)
                masks.append(_tight(crop, a0, b0, (height, width)))
            kept.append(i)
        return pixel_sets, None if c.mask == "depth" else masks, kept


def _tight(crop: npt.NDArray[np.bool_], x0: int, y0: int, size: tuple[int, int]) -> Mask:
    """The mask of ``crop`` placed at (x0, y0), cut to its bounding box."""
    rows, cols = np.flatnonzero(crop.any(axis=1)), np.flatnonzero(crop.any(axis=0))
    return Mask(x0=x0 + int(cols[0]), y0=y0 + int(rows[0]), crop=crop[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1].copy(),
                image_size=size)

