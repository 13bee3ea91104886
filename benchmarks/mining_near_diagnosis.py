"""Where each missed < 30 m object is lost: proposals -> tracklets -> selection -> merged tracks (issue 12).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/mining_near_diagnosis.py --work W --kinds kitti,robotcar --seeds 1-10

``W/<kind>_full_<F>f_s<seed>/{drive.mcap,gt}`` as benchmarks/mining_kinds.py renders them (mined into
``mined/`` beside the drive). For every GT object eligible for the < 30 m track recall (>= 5 visible
frames < 30 m) that no predicted track recalls (box IoU >= 0.5 in >= 50 % of those frames), the first
stage whose output covers fewer than half of its eligible frames (IoU >= 0.5):

* ``proposal``: no proposal in >= half the frames;
* ``tracklet``: proposals, but no tracklet hypothesis (birth rules, association gates) covers them;
* ``selection``: tracklets, but the tracklets selected in those frames do not;
* ``broken``: selected tracklets cover them, but no single merged track does (merging, link_gap);
* ``box``: a merged track follows the object (IoU >= 0.3 in >= half the frames) but its box misses 0.5.

Also prints the recall table (near known / unknown, 30-60 m, HOTA) per seed and pooled.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mining_kinds import parse_seeds  # noqa: E402

STAGES = ("proposal", "tracklet", "selection", "broken", "box", "other")


def _capturing_session():
    """A MiningSession subclass that keeps every tracklet and selected tracklet for diagnosis."""
    from fleetmine.mining.backend.session import MiningSession

    class Capturing(MiningSession):
        last: Capturing | None = None

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.all_tracklets: dict[int, object] = {}
            Capturing.last = self

        def update(self, frame, observations):
            super().update(frame, observations)
            for tr in self.tracker.active:
                self.all_tracklets[tr.id] = tr

        def finish(self):
            result = super().finish()
            for tr in self._pool.values():
                self.all_tracklets[tr.id] = tr
            return result

    return Capturing


def _coverage(boxes_by_frame: dict[int, list[tuple[int, tuple]]], gt_box, t: int, thr: float) -> set[int]:
    """Ids of the items whose box in frame t has IoU >= thr with gt_box."""
    from fleetmine.core.geometry import box_iou_matrix

    items = boxes_by_frame.get(t, [])
    if not items:
        return set()
    ious = box_iou_matrix(np.asarray([gt_box], float), np.asarray([b for _, b in items], float))[0]
    return {i for (i, _), v in zip(items, ious) if v >= thr}


def _best_single(covers: list[set[int]]) -> int:
    counts = Counter(i for c in covers for i in c)
    return max(counts.values()) if counts else 0


def _union(covers: list[set[int]]) -> int:
    return sum(1 for c in covers if c)


def _best_proposal_shape(prop_boxes: dict, seq, frames: list[tuple[int, int]]) -> dict:
    """Median over the frames of the best proposal's IoU and its width / height over the GT box's."""
    from fleetmine.core.geometry import box_iou_matrix

    ious, wr, hr, gw, gh = [], [], [], [], []
    for t, r in frames:
        g = np.asarray(seq.gt[t].boxes[r], float)
        gw.append(g[2] - g[0])
        gh.append(g[3] - g[1])
        items = prop_boxes.get(t, [])
        if not items:
            ious.append(0.0)
            continue
        b = np.asarray([x for _, x in items], float)
        iou = box_iou_matrix(g[None], b)[0]
        k = int(np.argmax(iou))
        ious.append(float(iou[k]))
        wr.append((b[k, 2] - b[k, 0]) / max(g[2] - g[0], 1e-6))
        hr.append((b[k, 3] - b[k, 1]) / max(g[3] - g[1], 1e-6))
    med = lambda v: round(float(np.median(v)), 2) if v else float("nan")  # noqa: E731
    return {"best_iou": med(ious), "w_ratio": med(wr), "h_ratio": med(hr), "gt_w": med(gw), "gt_h": med(gh)}


def _best_tracklet_info(tracklets, covers: list[set[int]], selection) -> dict:
    """Inliers, mean objectness and best unary (with offset) of the tracklet covering most frames."""
    from fleetmine.mining.backend.tracklet_steps import unary

    counts = Counter(i for c in covers for i in c)
    if not counts:
        return {}
    best = next(tr for tr in tracklets if tr.id == counts.most_common(1)[0][0])
    inl = [f for f in best.frames.values() if f.obs >= 0]
    best_unary = max(unary(best, t, selection, future=True) for t in best.frames) - selection.e1
    return {"tl_inliers": len(inl), "tl_span": [best.start, best.end],
            "tl_objectness": round(float(np.mean([f.objectness for f in inl])), 2),
            "tl_assoc": round(float(np.mean([f.association for f in inl])), 3), "tl_unary": round(best_unary, 2)}


def diagnose(seq, proposals, tracklets, selected, selection) -> list[dict]:
    """One row per eligible < 30 m GT object: class, known, frames, recalled, stage lost."""
    tl_boxes: dict[int, list] = {}
    for tr in tracklets:
        for t, f in tr.frames.items():
            tl_boxes.setdefault(t, []).append((tr.id, f.box))
    sel_boxes: dict[int, list] = {}
    for item in selected:
        for t in item.unary:
            if t in item.tracklet.frames:
                sel_boxes.setdefault(t, []).append((item.tracklet.id, item.tracklet.frames[t].box))
    prop_boxes = {t: list(enumerate(map(tuple, b))) for t, b in proposals.items()}
    pred_boxes = {t: list(zip(map(int, p.ids), map(tuple, p.boxes))) for t, p in enumerate(seq.pred)}
    rows = []
    frames_of: dict[int, list[tuple[int, int]]] = {}
    for t, gt in enumerate(seq.gt):
        for r, tid in enumerate(gt.ids):
            vis = gt.visible is None or bool(gt.visible[r])
            d = float(gt.distance[r]) if gt.distance is not None else np.nan
            if vis and d < 30.0:
                frames_of.setdefault(int(tid), []).append((t, r))
    for tid, frames in frames_of.items():
        if len(frames) < 5:
            continue
        need = 0.5 * len(frames)
        cov = {name: [_coverage(src, seq.gt[t].boxes[r], t, 0.5) for t, r in frames]
               for name, src in (("proposal", prop_boxes), ("tracklet", tl_boxes), ("selection", sel_boxes),
                                 ("track", pred_boxes))}
        loose = [_coverage(pred_boxes, seq.gt[t].boxes[r], t, 0.3) for t, r in frames]
        track = seq.gt_tracks.get(tid)
        shape = _best_proposal_shape(prop_boxes, seq, frames)
        row = {**shape, "id": tid, "cls": track.cls if track else "?", "known": bool(track and track.known),
               "frames": len(frames), "first": frames[0][0], "recalled": _best_single(cov["track"]) >= need,
               "proposal_frames": _union(cov["proposal"]), "tracklet_best": _best_single(cov["tracklet"]),
               "selected_union": _union(cov["selection"]), "track_best": _best_single(cov["track"])}
        row.update(_best_tracklet_info(tracklets, cov["tracklet"], selection))
        if row["recalled"]:
            row["stage"] = ""
        elif _union(cov["proposal"]) < need:
            row["stage"] = "proposal"
        elif _union(cov["tracklet"]) < need:
            row["stage"] = "tracklet"
        elif _union(cov["selection"]) < need:
            row["stage"] = "selection"
        elif _best_single(loose) >= need:
            row["stage"] = "box"
        elif _union(cov["track"]) >= need or _best_single(cov["selection"]) < need:
            row["stage"] = "broken"
        else:
            row["stage"] = "other"
        rows.append(row)
    return rows


def run(root: Path, kind: str, seed: int, config_path: str | None) -> tuple[list[dict], object]:
    import fleetmine.mining.pipeline as pipeline
    from fleetmine.mining import load_config
    from fleetmine.mining.evaluation_io import load_sequence
    from mining_kinds import evaluate

    capturing = _capturing_session()
    original = pipeline.MiningSession
    pipeline.MiningSession = capturing
    try:
        start = time.perf_counter()
        result = pipeline.mine_recording(root / "drive.mcap", root / "mined", config=load_config(config_path),
                                         overwrite=True, keep_proposals=True)
        seconds = time.perf_counter() - start
    finally:
        pipeline.MiningSession = original
    session = capturing.last
    seq = load_sequence(result.sidecar, root / "gt")
    proposals = {t: np.asarray(b, float).reshape(-1, 4) for t, b in result.proposal_boxes.items()}
    selected = [s for s in session._selected.values() if s.unary]
    rows = diagnose(seq, proposals, list(session.all_tracklets.values()), selected, session.config.selection)
    return rows, evaluate(kind, seed, True, result.sidecar, root / "gt", seconds)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", required=True)
    p.add_argument("--kinds", default="kitti,robotcar")
    p.add_argument("--seeds", default="1-10")
    p.add_argument("--config", default=None)
    p.add_argument("--json", default=None, help="write rows and per-seed results here")
    args = p.parse_args()
    frames = {"kitti": 20, "robotcar": 12}
    out = {"rows": [], "seeds": []}
    for kind in args.kinds.split(","):
        for seed in parse_seeds(args.seeds):
            root = Path(args.work) / f"{kind}_full_{frames[kind]}f_s{seed}"
            rows, res = run(root, kind, seed, args.config)
            for r in rows:
                r.update(kind=kind, seed=seed)
            out["rows"] += rows
            seed_row = {"kind": kind, "seed": seed, "near_known": res.near_known, "near_unknown": res.near_unknown,
                        "far_known": res.far_known, "far_unknown": res.far_unknown, "hota": res.hota,
                        "seconds": res.seconds}
            out["seeds"].append(seed_row)
            print(json.dumps(seed_row), flush=True)
            for r in rows:
                if not r["recalled"]:
                    print("   missed", json.dumps(r), flush=True)
    _summarise(out)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


def _summarise(out: dict) -> None:
    for kind in dict.fromkeys(s["kind"] for s in out["seeds"]):
        seeds = [s for s in out["seeds"] if s["kind"] == kind]
        tot = {k: [sum(s[k][0] for s in seeds if s[k]), sum(s[k][1] for s in seeds if s[k])]
               for k in ("near_known", "near_unknown", "far_known", "far_unknown")}
        print(kind, {k: f"{v[0]}/{v[1]}" for k, v in tot.items()},
              "HOTA mean", round(float(np.mean([s["hota"] for s in seeds])), 4))
        missed = [r for r in out["rows"] if r["kind"] == kind and not r["recalled"]]
        for known in (True, False):
            c = Counter(r["stage"] for r in missed if r["known"] == known)
            print("  ", "known" if known else "unknown", dict(c))
        print("   by class", dict(Counter((r["cls"], r["stage"]) for r in missed)))


if __name__ == "__main__":
    main()
