"""Why the 30-60 m objects get no proposal (issue 12): the front end alone, per eligible far object.

    .venv/bin/python benchmarks/mining_far_proposal_shapes.py DRIVE_DIR ... [--config C] [--verbose]

Runs the stereo front end (no back end) on each drive folder (``drive.mcap`` + ``gt/``), takes the
eligible 30-60 m objects (visible, >= 5 frames in the band, as ``mining_far_diagnosis.py``) and calls
one *proposal-stage miss* when fewer than half its frames have a proposal of box IoU >= 0.5. For
each miss it names the most frequent shape of its best proposal in the frames without one:
``none`` (best IoU < 0.1), ``wide`` (> 1.4 x the GT width), ``tall`` (> 1.4 x its height), ``short``
(< 0.7 x), ``narrow`` (< 0.7 x the width) or ``other``; and prints, for the ``wide`` frames, how far
the best proposal reaches past the GT box on each side (px quantiles). ``sliver``: median visible
GT box height < 10 px or width < 4 px. The best proposal's source (ground grid or far regions
before deduplication) is counted too.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mining_diagnosis_common import eligible_frames

FAR_BAND = (30.0, 60.0)


def box_iou(g: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one (4,) box with (N, 4) boxes (x0, y0, x1, y1): ``core.geometry.box_iou_matrix``'s row."""
    from fleetmine.core.geometry import box_iou_matrix

    return box_iou_matrix(g[None], boxes)[0]


def shape(g: np.ndarray, b: np.ndarray | None, iou: float) -> str:
    """The shape class of a best proposal ``b`` (IoU ``iou`` < 0.5) against the GT box ``g``."""
    if b is None or iou < 0.1:
        return "none"
    gw, gh, pw, ph = g[2] - g[0], g[3] - g[1], b[2] - b[0], b[3] - b[1]
    if pw > 1.4 * gw:
        return "wide"
    if ph > 1.4 * gh:
        return "tall"
    if ph < 0.7 * gh:
        return "short"
    return "narrow" if pw < 0.7 * gw else "other"


def front_end_boxes(drive: Path, config_path: str | None) -> dict[int, dict[str, np.ndarray]]:
    """Frame -> {"final", "far"}: (N, 4) boxes of the front end's proposals and of the far regions
    before deduplication."""
    from fleetmine.core.mcapio import RecordingReader
    from fleetmine.mining import load_config
    from fleetmine.mining.frontend import far_proposals as fp
    from fleetmine.mining.frontend.frame import FrontEndConfig
    from fleetmine.mining.pipeline import _frame_stream, detect_sensors

    config = FrontEndConfig.from_mapping(load_config(config_path).frontend)
    seen: dict[str, list] = {"far": []}
    original = fp.WithFarProposals.far

    def far(self, frame):
        seen["far"] = original(self, frame)
        return seen["far"]

    out = {}
    fp.WithFarProposals.far = far
    try:
        with RecordingReader(drive / "drive.mcap") as reader:
            for data, obs in _frame_stream(reader, detect_sensors(reader), config, {}, {}, [], []):
                out[data.index] = {k: np.array([o.box for o in v], float).reshape(-1, 4)
                                   for k, v in (("final", obs), ("far", seen["far"]))}
                seen["far"] = []
    finally:
        fp.WithFarProposals.far = original
    return out


def main(argv: list[str] | None = None) -> None:
    from fleetmine.mining.evaluation_io import load_ground_truth_sequence

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("drives", nargs="+", type=Path)
    p.add_argument("--config", default=None)
    p.add_argument("--verbose", action="store_true")
    a = p.parse_args(argv)
    shapes, classes, ok, misses, slivers, sources = Counter(), Counter(), 0, 0, 0, Counter()
    excess: list[tuple[float, float]] = []
    for drive in a.drives:
        gt = load_ground_truth_sequence(drive / "gt")
        boxes = front_end_boxes(drive, a.config)
        for tid, frames in eligible_frames(gt, FAR_BAND[1], FAR_BAND[0]).items():
            rows = [(np.asarray(gt.gt[t].boxes[r], float), boxes[t]) for t, r in frames]
            best = []
            for g, b in rows:
                v = box_iou(g, b["final"])
                k = int(v.argmax()) if len(v) else -1
                best.append((float(v[k]) if k >= 0 else 0.0, b["final"][k] if k >= 0 else None))
            if sum(i >= 0.5 for i, _ in best) >= 0.5 * len(rows):
                ok += 1
                continue
            misses += 1
            frame_shapes = Counter()
            for (g, b), (i, bb) in zip(rows, best, strict=True):
                if i >= 0.5:
                    continue
                s = shape(g, bb, i)
                frame_shapes[s] += 1
                if s == "wide":
                    excess.append((g[0] - bb[0], bb[2] - g[2]))
                    vf = box_iou(g, b["far"])
                    sources["far regions" if len(vf) and vf.max() >= i - 1e-9 else "ground grid"] += 1
            main_shape = frame_shapes.most_common(1)[0][0]
            h = np.median([g[3] - g[1] for g, _ in rows])
            w = np.median([g[2] - g[0] for g, _ in rows])
            slivers += bool(h < 10 or w < 4)
            track = gt.gt_tracks.get(tid)
            cls = track.cls if track else "?"
            shapes[main_shape] += 1
            classes[(cls, main_shape)] += 1
            if a.verbose:
                print(f"{drive.name} gt {tid} {cls} {w:.0f} x {h:.0f} px: {dict(frame_shapes)}")
    print(f"objects with a proposal in half their frames: {ok}; proposal-stage misses: {misses} "
          f"(slivers {slivers}); main shape: {dict(shapes)}")
    print("by class:", ", ".join(f"{c} {s} {n}" for (c, s), n in classes.most_common()))
    if excess:
        e = np.array(excess)
        q = [10, 25, 50, 75, 90]
        print(f"'wide' frames ({len(e)}): left excess px {np.percentile(e[:, 0], q).round(1)}, right "
              f"{np.percentile(e[:, 1], q).round(1)}; best proposal from {dict(sources)}")


if __name__ == "__main__":
    main()
