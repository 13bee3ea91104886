"""Where each missed < 30 m (or, with --far, 30-60 m) object is lost: proposals -> tracklets -> selection -> merged tracks (issue 12).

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
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mining_diagnosis_common import (  # noqa: E402
    Coverage,
    coverage,
    eligible_frames,
    first_lost,
    mine_captured,
    predicted_boxes_by_frame,
    proposal_boxes_by_frame,
    selected_boxes_by_frame,
    tracklet_boxes_by_frame,
)
from mining_kinds import parse_seeds  # noqa: E402

STAGES = ("proposal", "tracklet", "selection", "broken", "box", "other")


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


def _best_tracklet_info(tracklets, cover: Coverage, selection) -> dict:
    """Inliers, mean objectness and best unary (with offset) of the tracklet covering most frames."""
    from fleetmine.mining.backend.tracklet_steps import unary

    best_id = cover.most_common()
    if best_id is None:
        return {}
    best = next(tr for tr in tracklets if tr.id == best_id)
    inl = [f for f in best.frames.values() if f.obs >= 0]
    best_unary = max(unary(best, t, selection, future=True) for t in best.frames) - selection.e1
    return {"tl_inliers": len(inl), "tl_span": [best.start, best.end],
            "tl_objectness": round(float(np.mean([f.objectness for f in inl])), 2),
            "tl_assoc": round(float(np.mean([f.association for f in inl])), 3), "tl_unary": round(best_unary, 2)}


# the first stage lost: (name, coverage, measure); each stage's frames may come from several ids
_STEPS = (("proposal", "proposal", "union"), ("tracklet", "tracklet", "union"), ("selection", "selection", "union"))


def _stage(cover: dict[str, Coverage], loose: Coverage, need: float) -> str:
    """The stage that loses an object not recalled (see the module docstring)."""
    stage = first_lost(cover, need, _STEPS)
    if stage is not None:
        return stage
    if loose.best >= need:
        return "box"
    if cover["track"].union >= need or cover["selection"].best < need:
        return "broken"
    return "other"


def diagnose(seq, proposals, tracklets, session, band: tuple[float, float | None] = (30.0, None)) -> list[dict]:
    """One row per GT object eligible in the distance band ``(hi, lo)`` (default: < 30 m): class, known,
    frames, recalled, stage lost."""
    prop_boxes = proposal_boxes_by_frame(proposals)
    sources = {"proposal": prop_boxes, "tracklet": tracklet_boxes_by_frame(tracklets),
               "selection": selected_boxes_by_frame(session), "track": predicted_boxes_by_frame(seq)}
    rows = []
    for tid, frames in eligible_frames(seq, band[0], band[1]).items():
        need = 0.5 * len(frames)
        cov = {name: coverage(src, seq, frames) for name, src in sources.items()}
        track = seq.gt_tracks.get(tid)
        shape = _best_proposal_shape(prop_boxes, seq, frames)
        row = {**shape, "id": tid, "cls": track.cls if track else "?", "known": bool(track and track.known),
               "frames": len(frames), "first": frames[0][0], "recalled": cov["track"].best >= need,
               "proposal_frames": cov["proposal"].union, "tracklet_best": cov["tracklet"].best,
               "selected_union": cov["selection"].union, "track_best": cov["track"].best}
        row.update(_best_tracklet_info(tracklets, cov["tracklet"], session.config.selection))
        row["stage"] = "" if row["recalled"] else _stage(cov, coverage(sources["track"], seq, frames, 0.3), need)
        rows.append(row)
    return rows


def run(root: Path, kind: str, seed: int, config_path: str | None,
        band: tuple[float, float | None] = (30.0, None)) -> tuple[list[dict], object]:
    from fleetmine.mining.evaluation_io import load_sequence
    from mining_kinds import evaluate

    result, seen, seconds = mine_captured(root / "drive.mcap", config_path)
    seq = load_sequence(result.sidecar, root / "gt")
    rows = diagnose(seq, result.proposal_boxes, list(seen.hypotheses.values()), seen.session, band)
    return rows, evaluate(kind, seed, True, result.sidecar, root / "gt", seconds)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", required=True)
    p.add_argument("--kinds", default="kitti,robotcar")
    p.add_argument("--seeds", default="1-10")
    p.add_argument("--config", default=None)
    p.add_argument("--json", default=None, help="write rows and per-seed results here")
    p.add_argument("--far", action="store_true", help="diagnose the 30-60 m objects instead of the < 30 m ones")
    args = p.parse_args()
    band = (60.0, 30.0) if args.far else (30.0, None)
    frames = {"kitti": 20, "robotcar": 12}
    out = {"rows": [], "seeds": []}
    for kind in args.kinds.split(","):
        for seed in parse_seeds(args.seeds):
            root = Path(args.work) / f"{kind}_full_{frames[kind]}f_s{seed}"
            rows, res = run(root, kind, seed, args.config, band)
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
