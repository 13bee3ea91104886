"""Mining quality per source kind on named tuning seeds and >= 5 held-out seeds (``benchmarks/mining.py --per-kind``).

    .venv/bin/python benchmarks/mining.py --per-kind                      # all three kinds, full size
    .venv/bin/python benchmarks/mining.py --per-kind --kinds kitti --world real-calibrated

Every drive is a seeded synthetic drive of its kind written as unified MCAP exactly as the
sample writers do (KITTI-like rectified stereo PNG; RobotCar-like Bumblebee Bayer GBRG RawImage,
16 Hz, 0.24 m baseline; RGB-D airport with 16-bit depth, 10 m range), mined with the packaged
configuration and evaluated against its ground truth:

* track recall < 30 m, known / unknown (eligible: >= 5 visible frames in the band; recalled: one
  predicted track with IoU >= 0.5 in >= 50 % of them);
* stereo kinds: track recall 30-60 m (GT boxes outside 30-60 m made invisible, then the same rule);
* RGB-D: track recall within the sensor's range (< ``DEPTH_MAX_M``) as well;
* HOTA (class-agnostic, box IoU).

Tuning seeds (parameters were chosen on them): 1-10 of every kind (until issue 12's last session:
KITTI-like 1, 2, RobotCar 5, RGB-D 1-4; that session chose on 1-10). Held-out seeds 11-20 (RGB-D
also 21-35, as few objects stay >= 5 frames within its 10 m range) were not used to choose any
parameter of mining, the classifier (trained on 100-107) or the synthetic world; ``--held-out``
names others (e.g. 21-30 for the stereo kinds, a set first run after that session's choices).

RGB-D drives carry the Asus Xtion Pro Live sensor model (``fleetmine.samples.depth_sensor``);
``--depth-sensor ideal`` renders them with the exact 10 m depth of the drives before issue 12.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

TUNING = {kind: tuple(range(1, 11)) for kind in ("kitti", "robotcar", "rgbd")}
HELD_OUT = tuple(range(11, 21))
HELD_OUT_EXTRA = {"rgbd": tuple(range(21, 36))}
FRAMES = {"kitti": 20, "robotcar": 12, "rgbd": 30}
FAR_BAND = (30.0, 60.0)


@dataclass(frozen=True, kw_only=True)
class SeedResult:
    kind: str
    seed: int
    tuning: bool
    near_known: tuple[int, int]
    near_unknown: tuple[int, int]
    far_known: tuple[int, int] | None
    far_unknown: tuple[int, int] | None
    range_known: tuple[int, int] | None
    range_unknown: tuple[int, int] | None
    view_known: tuple[int, int] | None
    view_unknown: tuple[int, int] | None
    hota: float
    seconds: float


def make_drive(kind: str, frames: int, seed: int, size: str, world: str, work: Path, console: Console,
               depth_sensor: str = "xtion-pro-live") -> tuple[Path, Path]:
    """The drive's MCAP and ground-truth directory, rendered once under ``work``."""
    from fleetmine.samples import GroundTruthSink, McapSink, feed, generate

    root = work / f"{kind}_{size}_{frames}f_s{seed}" if world == "default" else \
        work / f"{kind}_{size}_{frames}f_s{seed}_{world}"
    if kind == "rgbd" and depth_sensor != "xtion-pro-live":
        root = root.with_name(f"{root.name}_{depth_sensor}")
    mcap, gt = root / "drive.mcap", root / "gt"
    if mcap.is_file() and gt.is_dir():
        return mcap, gt
    root.mkdir(parents=True, exist_ok=True)
    drive = generate(kind=kind, frames=frames, seed=seed, size=size, world=world,
                     **({"depth_sensor": depth_sensor} if kind == "rgbd" else {}))
    start = time.perf_counter()
    with console.status(f"rendering {frames} {size} {kind} frames (seed {seed}, world {world})"):
        feed(drive, [McapSink(drive, mcap), GroundTruthSink(drive, gt)])
    console.print(f"rendered {kind} seed {seed} in {time.perf_counter() - start:.1f} s")
    return mcap, gt


def _band(seq, lo: float, hi: float):
    """The sequence with GT boxes outside [lo, hi) m made invisible (so recall counts only the band)."""
    gt = []
    for frame in seq.gt:
        d = frame.distance if frame.distance is not None else np.full(len(frame.ids), np.nan)
        vis = frame.visible if frame.visible is not None else np.ones(len(frame.ids), bool)
        gt.append(replace(frame, visible=vis & (d >= lo) & (d < hi)))
    return replace(seq, gt=gt)


def _in_depth_view(seq, max_m: float, size: tuple[int, int], min_inside: float = 0.5):
    """The sequence with GT boxes made invisible unless < ``max_m`` away and at least ``min_inside`` of
    the box lies in the depth sensor's field of view (the image less its registered-depth border
    band, ``samples.depth_sensor``; ``size`` = (width, height))."""
    from fleetmine.samples.depth_sensor import XTION_PRO_LIVE

    w, h = size
    top, bottom, left, right = (round(b * s) for b, s in zip(XTION_PRO_LIVE.border_px, (h / 480, h / 480, w / 640, w / 640)))
    gt = []
    for frame in seq.gt:
        b = np.asarray(frame.boxes, dtype=np.float64).reshape(-1, 4)
        d = frame.distance if frame.distance is not None else np.full(len(frame.ids), np.nan)
        vis = frame.visible if frame.visible is not None else np.ones(len(frame.ids), bool)
        iw = np.clip(np.minimum(b[:, 2], w - right) - np.maximum(b[:, 0], left), 0, None)
        ih = np.clip(np.minimum(b[:, 3], h - bottom) - np.maximum(b[:, 1], top), 0, None)
        area = np.maximum((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]), 1e-9)
        gt.append(replace(frame, visible=vis & (d < max_m) & (iw * ih / area >= min_inside)))
    return replace(seq, gt=gt)


def _pair(recall: dict[str, tuple[int, int]], group: str) -> tuple[int, int]:
    return recall.get(group, (0, 0))


def evaluate(kind: str, seed: int, tuning: bool, sidecar: Path, gt: Path, seconds: float) -> SeedResult:
    from fleetmine.mining.evaluation import evaluate_sequence, track_recall
    from fleetmine.mining.evaluation_io import load_sequence
    from fleetmine.samples.writers.common import DEPTH_MAX_M

    seq = load_sequence(sidecar, gt)
    near = track_recall(seq)
    far = rng = view = None
    if kind == "rgbd":
        rng = track_recall(seq, distance_split=DEPTH_MAX_M)
        view = track_recall(_in_depth_view(seq, DEPTH_MAX_M, _image_size(gt)))
    else:
        far = track_recall(_band(seq, *FAR_BAND))
    report = evaluate_sequence(seq)
    return SeedResult(kind=kind, seed=seed, tuning=tuning, near_known=_pair(near, "known_near"),
                      near_unknown=_pair(near, "unknown_near"),
                      far_known=_pair(far, "known") if far is not None else None,
                      far_unknown=_pair(far, "unknown") if far is not None else None,
                      range_known=_pair(rng, "known_near") if rng is not None else None,
                      range_unknown=_pair(rng, "unknown_near") if rng is not None else None,
                      view_known=_pair(view, "known") if view is not None else None,
                      view_unknown=_pair(view, "unknown") if view is not None else None,
                      hota=float(report.metrics["HOTA"]), seconds=seconds)


def run_seed(kind: str, seed: int, tuning: bool, args, console: Console) -> SeedResult:
    from fleetmine.mining import load_config, mine_recording

    frames = args.frames or FRAMES[kind]
    mcap, gt = make_drive(kind, frames, seed, args.size, args.world, Path(args.work), console,
                          getattr(args, "depth_sensor", "xtion-pro-live"))
    start = time.perf_counter()
    result = mine_recording(mcap, mcap.parent / "mined", config=load_config(args.config), overwrite=True)
    seconds = time.perf_counter() - start
    out = evaluate(kind, seed, tuning, result.sidecar, gt, seconds)
    console.print(f"{kind} seed {seed}{' (tuning)' if tuning else ''}: {frames} frames mined in {seconds:.1f} s; "
                  f"< 30 m known {_fmt(out.near_known)}, unknown {_fmt(out.near_unknown)}, HOTA {out.hota:.3f}")
    return out


def _ratio(pair: tuple[int, int] | None) -> float:
    return pair[0] / pair[1] if pair is not None and pair[1] else float("nan")


def _fmt(pair: tuple[int, int] | None) -> str:
    if pair is None:
        return ""
    return f"{_ratio(pair):.2f} ({pair[0]}/{pair[1]})" if pair[1] else "- (0/0)"


def _summary(pairs: list[tuple[int, int] | None]) -> tuple[str, str]:
    """(mean over seeds with eligible tracks, pooled counts) and the worst seed."""
    valid = [p for p in pairs if p is not None and p[1]]
    if not valid:
        return "-", "-"
    ratios = [_ratio(p) for p in valid]
    hit, total = sum(p[0] for p in valid), sum(p[1] for p in valid)
    return f"{np.mean(ratios):.2f} ({hit}/{total})", f"{min(ratios):.2f}"


COLUMNS = (("< 30 m known", "near_known"), ("< 30 m unknown", "near_unknown"), ("30-60 m known", "far_known"),
           ("30-60 m unknown", "far_unknown"), ("in range known", "range_known"),
           ("in range unknown", "range_unknown"), ("in depth view known", "view_known"),
           ("in depth view unknown", "view_unknown"))


def _image_size(gt: Path) -> tuple[int, int]:
    """(width, height) of a ground-truth folder's images (its calibration)."""
    import json

    info = json.loads((gt / "drive.json").read_text())
    return int(info["width"]), int(info["height"])


def table(results: list[SeedResult], title: str) -> Table:
    t = Table("kind", "seeds", *(c for c, _ in COLUMNS), "HOTA", title=title)
    for kind in dict.fromkeys(r.kind for r in results):
        mine = [r for r in results if r.kind == kind]
        for r in (r for r in mine if r.tuning):
            t.add_row(kind, f"tuning {r.seed}", *(_fmt(getattr(r, f)) for _, f in COLUMNS), f"{r.hota:.3f}")
        held = [r for r in mine if not r.tuning]
        if held:
            summaries = [_summary([getattr(r, f) for r in held]) for _, f in COLUMNS]
            hotas = [r.hota for r in held]
            t.add_row(kind, "held-out mean", *(s[0] for s in summaries), f"{np.mean(hotas):.3f}")
            t.add_row(kind, "held-out worst", *(s[1] for s in summaries), f"{min(hotas):.3f}")
    return t


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"11-20,25"`` -> (11, ..., 20, 25)."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.strip().partition("-")
        seeds.extend(range(int(lo), int(hi or lo) + 1))
    return tuple(seeds)


def run_per_kind(args, console: Console) -> list[SeedResult]:
    results = []
    for kind in args.kinds.split(","):
        if args.held_out == "none":  # tuning seeds only
            held: tuple[int, ...] = ()
        elif args.held_out:
            held = parse_seeds(args.held_out)
        else:
            held = HELD_OUT + HELD_OUT_EXTRA.get(kind, ())
        chosen = getattr(args, "tuning", None)
        tuning = () if getattr(args, "held_out_only", False) else (parse_seeds(chosen) if chosen else TUNING[kind])
        for seed in tuning:
            results.append(run_seed(kind, seed, True, args, console))
        for seed in held:
            results.append(run_seed(kind, seed, False, args, console))
    frames = ", ".join(f"{k} {args.frames or FRAMES[k]}" for k in args.kinds.split(","))
    held_seeds = sorted({r.seed for r in results if not r.tuning})
    console.print(table(results, f"mining per source kind ({args.size} size, world {args.world}; frames: {frames}; "
                                 f"RGB-D depth sensor {getattr(args, 'depth_sensor', 'xtion-pro-live')}; "
                                 f"held-out seeds {','.join(map(str, held_seeds))}: recall mean over seeds "
                                 "(pooled hits/eligible) and worst seed)"))
    return results
