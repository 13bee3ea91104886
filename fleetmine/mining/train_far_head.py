"""Train the far-range proposal head (``frontend/far_head.py``) on labelled stereo drives.

    python tools/train_far_head.py --out fleetmine/mining/weights/far_head.pt

Each training frame is what mining sees: the drive's MCAP goes through the front end's geometry
(``FrontEnd.prepare``: SGBM depth, ground plane, local ground map), and ``far_head.head_input`` of
its horizon band is the input. Targets are category-agnostic: every visible ground-truth object
at >= ``min_target_m`` whose box centre lies in the band is a positive (a Gaussian peak at its
centre, its log box size and sub-cell offset); nearer objects and barely visible ones are left
out of the loss (their boxes are "ignore"), so the head is not taught that a near car is no object.

Drives come from the caller (``tools/train_far_head.py`` renders the synthetic world's seeds 200-223
and holds out 250-253; none is a seed any benchmark or test evaluates on). The command prints the
held-out drives' box recall at IoU >= 0.5 for 30-60 m objects and the false boxes per frame, and the
checkpoint stores them.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import MiningError
from fleetmine.core.geometry import box_iou_matrix
from fleetmine.mining.frontend.far_head import (STRIDE, FarHeadConfig, band_rows, build_far_head, decode,
                                                head_input)

__all__ = ["FarSample", "HeadTrainConfig", "evaluate", "focal_loss", "samples_from_drive", "targets", "train"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class HeadTrainConfig:
    """Training settings (module docstring)."""

    out: Path
    seed: int = 0
    min_target_m: float = 18.0
    crop_width: int = 384
    batch_size: int = 8
    steps: int = 4000
    lr: float = 2e-3
    width: int = 32
    threads: int = 2
    eval_min_m: float = 30.0
    eval_max_m: float = 60.0


@dataclass(frozen=True, kw_only=True, eq=False)
class FarSample:
    """One frame's head input (float16) and its ground truth in input pixels."""

    x: npt.NDArray[np.float16]            # (C, h, w)
    boxes: npt.NDArray[np.float32]        # (N, 4) positives, x0 y0 x1 y1 (x1 / y1 exclusive)
    ignore: npt.NDArray[np.float32]       # (M, 4) boxes left out of the loss
    distance: npt.NDArray[np.float32]     # (N,) of the positives, m


def samples_from_drive(mcap: Path, gt_dir: Path, *, min_target_m: float = 18.0,
                       head: FarHeadConfig | None = None, frame_stride: int = 1) -> list[FarSample]:
    """The frames of a labelled stereo drive as training samples (module docstring)."""
    from fleetmine.core.mcapio import RecordingReader
    from fleetmine.mining.config import load_config
    from fleetmine.mining.evaluation_io import load_ground_truth_sequence
    from fleetmine.mining.frontend.frame import FrontEnd, FrontEndConfig
    from fleetmine.mining.pipeline import detect_sensors

    head = head or FarHeadConfig()
    fe = replace(FrontEndConfig.from_mapping(load_config(None).frontend), egomotion="none")
    gt = load_ground_truth_sequence(gt_dir)
    out: list[FarSample] = []
    with RecordingReader(mcap) as reader:
        setup = detect_sensors(reader)
        if setup.kind != "stereo":
            raise MiningError(f"{str(mcap)!r} is not a stereo recording; the far head trains on stereo drives.")
        rig = reader.stereo_rig(setup.camera, setup.right or "")
        frontend = FrontEnd(fe, rig=rig)
        frames = reader.stereo_frames(setup.camera, setup.right or "", tolerance_ns=setup.pair_tolerance_ns)
        for index, frame in enumerate(frames):
            if index >= len(gt.gt):
                break
            data = frontend.prepare(frame, index)
            if index % frame_stride:
                continue
            r0, r1 = band_rows(data, head)
            if r1 - r0 < 4 * STRIDE:
                continue
            g = gt.gt[index]
            boxes = np.asarray(g.boxes, np.float32).reshape(-1, 4).copy()
            boxes[:, [1, 3]] -= r0
            dist = np.asarray(g.distance if g.distance is not None else np.full(len(boxes), np.inf), np.float32)
            vis = np.asarray(g.visible if g.visible is not None else np.ones(len(boxes), bool), bool)
            cy = (boxes[:, 1] + boxes[:, 3]) / 2
            pos = vis & (dist >= min_target_m) & (cy >= 0) & (cy < r1 - r0)
            out.append(FarSample(x=head_input(data, (r0, r1)).astype(np.float16), boxes=boxes[pos],
                                 ignore=boxes[~pos], distance=dist[pos]))
    return out


def targets(sample: FarSample, x0: int, width: int, flip: bool) -> tuple[npt.NDArray[np.float32], ...]:
    """(heat (h, w), weight (h, w), size+offset (4, h, w), regression mask (h, w)) at STRIDE for the
    columns x0 .. x0 + width of a sample, mirrored with ``flip``."""
    h = sample.x.shape[1] // STRIDE
    w = width // STRIDE
    heat = np.zeros((h, w), np.float32)
    weight = np.ones((h, w), np.float32)
    reg = np.zeros((4, h, w), np.float32)
    reg_mask = np.zeros((h, w), np.float32)

    def shifted(boxes: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        b = boxes.copy()
        b[:, [0, 2]] -= x0
        if flip:
            b[:, [0, 2]] = width - b[:, [2, 0]]
        return b

    for bx0, by0, bx1, by1 in shifted(sample.ignore):
        c0, c1 = int(max(0, np.floor(bx0 / STRIDE))), int(min(w, np.ceil(bx1 / STRIDE)))
        r0, r1 = int(max(0, np.floor(by0 / STRIDE))), int(min(h, np.ceil(by1 / STRIDE)))
        weight[r0:r1, c0:c1] = 0.0
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    for bx0, by0, bx1, by1 in shifted(sample.boxes):
        bw, bh = bx1 - bx0, by1 - by0
        cx, cy = (bx0 + bx1) / 2 / STRIDE, (by0 + by1) / 2 / STRIDE
        if not (0 <= cx < w and 0 <= cy < h) or bw < 2 or bh < 2:
            continue
        sigma = max(0.6, min(bw, bh) / STRIDE / 5.0)
        ix, iy = int(cx), int(cy)
        g = np.exp(-((xx - ix) ** 2 + (yy - iy) ** 2) / (2 * sigma ** 2))
        heat = np.maximum(heat, g)
        reg[:, iy, ix] = (np.log(bw), np.log(bh), cx - ix - 0.5, cy - iy - 0.5)
        reg_mask[iy, ix] = 1.0
        weight[iy, ix] = 1.0
    return heat, weight, reg, reg_mask


def focal_loss(logits, heat, weight):
    """CenterNet's penalty-reduced focal loss, normalised by the number of centres."""
    import torch

    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = (heat >= 1.0).float()
    pos_loss = -torch.log(p) * (1 - p) ** 2 * pos
    neg_loss = -torch.log(1 - p) * p ** 2 * (1 - heat) ** 4 * (1 - pos) * weight
    return (pos_loss.sum() + neg_loss.sum()) / pos.sum().clamp(min=1.0)


def _batch(samples: Sequence[FarSample], idx: npt.NDArray[np.int64], config: HeadTrainConfig,
           rng: np.random.Generator):
    import torch

    xs, heats, weights, regs, masks = [], [], [], [], []
    height = min(samples[i].x.shape[1] for i in idx)
    for i in idx:
        s = samples[i]
        width = min(config.crop_width, s.x.shape[2] // STRIDE * STRIDE)
        x0 = int(rng.integers(0, s.x.shape[2] - width + 1)) // STRIDE * STRIDE
        flip = bool(rng.random() < 0.5)
        x = s.x[:, :height, x0:x0 + width].astype(np.float32)
        if flip:
            x = x[:, :, ::-1]
        x = x.copy()
        x[:3] = np.clip((x[:3] + 1) * rng.uniform(0.75, 1.25) - 1 + rng.uniform(-0.1, 0.1), -1, 1)
        heat, weight, reg, mask = targets(replace(s, x=s.x[:, :height]), x0, width, flip)
        xs.append(x), heats.append(heat), weights.append(weight), regs.append(reg), masks.append(mask)
    width = min(a.shape[2] for a in xs)
    cut = width // STRIDE
    return (torch.from_numpy(np.stack([a[:, :, :width] for a in xs])),
            torch.from_numpy(np.stack([a[:, :cut] for a in heats])), torch.from_numpy(np.stack([a[:, :cut] for a in weights])),
            torch.from_numpy(np.stack([a[:, :, :cut] for a in regs])), torch.from_numpy(np.stack([a[:, :cut] for a in masks])))


def _loss(model, batch):
    import torch

    x, heat, weight, reg, mask = batch
    out = model(x)
    focal = focal_loss(out[:, 0], heat, weight)
    n = mask.sum().clamp(min=1.0)
    l1 = (torch.abs(out[:, 1:5] - reg) * mask[:, None]).sum() / n
    return focal + 0.5 * l1, float(focal.detach()), float(l1.detach())


def evaluate(model, samples: Sequence[FarSample], config: HeadTrainConfig, *, min_score: float = 0.3) -> dict[str, float]:
    """Box recall (IoU >= 0.5) of the positives at eval_min_m .. eval_max_m and false boxes (IoU < 0.3
    with every object, ignored ones included) per frame, at ``min_score``."""
    import torch

    model.eval()
    hits = total = false = 0
    with torch.inference_mode():
        for s in samples:
            out = model(torch.from_numpy(s.x.astype(np.float32))[None])[0].numpy()
            boxes, _ = decode(out, min_score=min_score, limit=100)
            band = (s.distance >= config.eval_min_m) & (s.distance < config.eval_max_m)
            if len(boxes):
                iou = box_iou_matrix(s.boxes, boxes) if len(s.boxes) else np.zeros((0, len(boxes)))
                hits += int((iou[band].max(axis=1, initial=0.0) >= 0.5).sum()) if band.any() else 0
                every = np.concatenate([s.boxes, s.ignore])
                best = box_iou_matrix(boxes, every).max(axis=1, initial=0.0) if len(every) else np.zeros(len(boxes))
                false += int((best < 0.3).sum())
            total += int(band.sum())
    model.train()
    return {"recall_30_60": hits / max(total, 1), "objects_30_60": float(total),
            "false_per_frame": false / max(len(samples), 1)}


def train(train_samples: Sequence[FarSample], test_samples: Sequence[FarSample], config: HeadTrainConfig) -> dict:
    """Train the head; returns the checkpoint dict (also written to ``config.out``)."""
    import torch

    if not train_samples:
        raise MiningError("no training frames: the drives gave no stereo frames with a horizon band.")
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    rng = np.random.default_rng(config.seed)
    model = build_far_head(config.width)
    optimiser = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=1e-4)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, max_lr=config.lr, total_steps=config.steps, pct_start=0.1)
    start = time.perf_counter()
    running = []
    for step in range(config.steps):
        idx = rng.choice(len(train_samples), size=min(config.batch_size, len(train_samples)), replace=False)
        loss, focal, l1 = _loss(model, _batch(train_samples, idx, config, rng))
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        running.append((focal, l1))
        if (step + 1) % 200 == 0 or step + 1 == config.steps:
            f, r = np.mean(running, axis=0)
            running = []
            log.info("step %d/%d: focal %.3f, box %.3f (%.0f s)", step + 1, config.steps, f, r, time.perf_counter() - start)
    held_out = evaluate(model, test_samples, config) if test_samples else {}
    checkpoint = {"kind": "far_head", "width": config.width, "state_dict": model.state_dict(),
                  "held_out": held_out, "train_frames": len(train_samples),
                  "config": {k: str(v) for k, v in asdict(config).items()}}
    out = Path(config.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".partial")
    torch.save(checkpoint, tmp)
    tmp.replace(out)
    return checkpoint


def drives_in(folders: Sequence[Path]) -> list[tuple[Path, Path]]:
    """(drive.mcap, gt) of each folder; MiningError naming the folder that lacks them."""
    out = []
    for folder in folders:
        mcap, gt = Path(folder) / "drive.mcap", Path(folder) / "gt"
        if not mcap.is_file() or not gt.is_dir():
            raise MiningError(f"{str(folder)!r} holds no drive.mcap and gt/ (a labelled drive folder).")
        out.append((mcap, gt))
    return out


def _samples_of(drives: Sequence[tuple[Path, Path]], config: HeadTrainConfig, what: str) -> list[FarSample]:
    out: list[FarSample] = []
    for k, (mcap, gt) in enumerate(drives, 1):
        out += samples_from_drive(mcap, gt, min_target_m=config.min_target_m)
        log.info("%s drive %d/%d (%s): %d frames so far", what, k, len(drives), mcap.parent.name, len(out))
    return out


def cli(argv: Sequence[str] | None = None, *, render=None) -> int:
    """``train_far_head`` command line; ``render(kind, seed, frames, world, root) -> folder`` makes drives."""
    parser = argparse.ArgumentParser(prog="train_far_head", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="checkpoint to write")
    parser.add_argument("--drives", type=Path, nargs="*", default=None,
                        help="labelled drive folders (drive.mcap + gt/) to train on instead of rendering")
    parser.add_argument("--held-out", type=Path, nargs="*", default=None, help="labelled drive folders to evaluate on")
    parser.add_argument("--work", type=Path, default=Path("far_head_drives"), help="where rendered drives go")
    parser.add_argument("--steps", type=int, default=HeadTrainConfig.steps)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=HeadTrainConfig.threads)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", force=True)
    if args.drives is None:
        if render is None:
            raise SystemExit("train_far_head: give --drives (no renderer was handed in)")
        train_dirs = [render(kind, seed, frames, world, args.work) for kind, seed, frames, world in TRAINING_DRIVES]
        test_dirs = [render(kind, seed, frames, "default", args.work) for kind, seed, frames in HELD_OUT_DRIVES]
    else:
        train_dirs, test_dirs = args.drives, args.held_out or []
    config = HeadTrainConfig(out=args.out, steps=args.steps, seed=args.seed, threads=args.threads)
    start = time.perf_counter()
    train_samples = _samples_of(drives_in(train_dirs), config, "training")
    test_samples = _samples_of(drives_in(test_dirs), config, "held-out")
    log.info("%d training and %d held-out frames in %.0f s", len(train_samples), len(test_samples), time.perf_counter() - start)
    checkpoint = train(train_samples, test_samples, config)
    held = checkpoint["held_out"]
    if held:
        print(f"held-out: 30-60 m box recall {held['recall_30_60']:.3f} of {held['objects_30_60']:.0f}, "
              f"{held['false_per_frame']:.2f} false boxes per frame")
    print(f"wrote {args.out}")
    return 0


# (kind, seed, frames, world): the packaged weights' drives; seeds no benchmark or test evaluates on
TRAINING_DRIVES = ([("kitti", s, 10, "default") for s in range(200, 218)]
                   + [("robotcar", s, 8, "default") for s in range(200, 218)]
                   + [("kitti", s, 10, "real-calibrated") for s in range(218, 224)]
                   + [("robotcar", s, 8, "real-calibrated") for s in range(218, 224)])
HELD_OUT_DRIVES = [("kitti", 250, 10), ("kitti", 251, 10), ("robotcar", 250, 8), ("robotcar", 251, 8)]
