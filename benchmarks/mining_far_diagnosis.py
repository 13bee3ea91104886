"""Where the 30-60 m objects are lost (issue 12): every eligible far object of a drive, the stage
that loses it.

    .venv/bin/python benchmarks/mining_far_diagnosis.py --work W --kinds kitti,robotcar --seeds 1-10
    .venv/bin/python benchmarks/mining_far_diagnosis.py --work W --config my.toml --json out.json

``--work`` holds ``<kind>_full_<F>f_s<seed>/{drive.mcap,gt}`` as ``benchmarks/mining.py --per-kind``
renders them (KITTI-like 20 frames, RobotCar 12); they are rendered there when missing, and
mined into ``mined/`` beside them. Eligible and recalled as in ``--per-kind``: GT boxes outside
30-60 m made invisible, >= 5 visible frames, recalled = one predicted track with box IoU >= 0.5
in >= 50 % of them. A missed object's stage is the first of:

* ``no proposal``: a proposal with box IoU >= 0.5 in fewer than half its frames;
* ``proposal, no tracklet``: no single tracklet (every hypothesis the tracker exported) covers it
  (box IoU >= 0.5) in half its frames;
* ``tracklet, not selected``: no single selected tracklet does, in the frames it was selected in;
* ``fragmented``: the predicted tracks together cover half its frames, none alone;
* ``selected, box lost``: the rest (merging or write-back lost the boxes).

The tracker's and the session's internals are captured by ``mining_diagnosis_common.capture_internals``
(the tracklets the tracker exported, the session's selection).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from mining_diagnosis_common import (
    coverage,
    eligible_frames,
    first_lost,
    mine_captured,
    predicted_boxes_by_frame,
    proposal_boxes_by_frame,
    selected_boxes_by_frame,
    tracklet_boxes_by_frame,
)
from mining_kinds import FAR_BAND, FRAMES, _band, make_drive, parse_seeds
from rich.console import Console
from rich.table import Table

# the first stage lost: (name, coverage, measure); the tracklet and selection stages need one tracklet
_STEPS = (("no proposal", "proposal", "union"), ("proposal, no tracklet", "tracklet", "best"),
          ("tracklet, not selected", "selected", "best"))
STAGES = ("recalled", "no proposal", "proposal, no tracklet", "tracklet, not selected", "fragmented",
          "selected, box lost")


def diagnose(kind: str, seed: int, args, console: Console) -> tuple[list[dict], dict]:
    from fleetmine.mining.evaluation import evaluate_sequence, track_recall
    from fleetmine.mining.evaluation_io import load_sequence

    mcap, gt = make_drive(kind, FRAMES[kind], seed, "full", "default", Path(args.work), console)
    res, seen, seconds = mine_captured(mcap, args.config)
    seq = load_sequence(res.sidecar, gt)
    band = _band(seq, *FAR_BAND)
    sources = {"proposal": proposal_boxes_by_frame(res.proposal_boxes), "tracklet": tracklet_boxes_by_frame(seen.exported),
               "selected": selected_boxes_by_frame(seen.session), "track": predicted_boxes_by_frame(seq)}
    rows = []
    for tid, frames in eligible_frames(seq, FAR_BAND[1], FAR_BAND[0]).items():
        cover = {k: coverage(src, seq, frames) for k, src in sources.items()}
        need = 0.5 * len(frames)
        if cover["track"].best >= need:
            stage = "recalled"
        else:
            stage = first_lost(cover, need, _STEPS) or ("fragmented" if cover["track"].union >= need
                                                        else "selected, box lost")
        track = seq.gt_tracks.get(tid)
        widths = [float(seq.gt[t].boxes[r][2]) - float(seq.gt[t].boxes[r][0]) for t, r in frames]
        rows.append({"kind": kind, "seed": seed, "track": tid, "cls": track.cls if track else "unknown",
                     "known": bool(track and track.known), "frames": len(frames), "stage": stage,
                     "width_px": float(np.median(widths)), "proposal_frames": cover["proposal"].union})
    near, far = track_recall(seq), track_recall(band)
    summary = {"kind": kind, "seed": seed, "near": near, "far": far, "hota": float(evaluate_sequence(seq).metrics["HOTA"]),
               "seconds": seconds}
    console.print(f"{kind} seed {seed}: 30-60 m known {far.get('known')}, unknown {far.get('unknown')}; "
                  f"HOTA {summary['hota']:.3f} ({seconds:.1f} s)")
    return rows, summary


def table(rows: list[dict]) -> Table:
    t = Table("kind", "eligible known / unknown", *STAGES, title="30-60 m objects: the stage that loses them "
              "(known / unknown)")
    for kind in dict.fromkeys(r["kind"] for r in rows):
        mine = [r for r in rows if r["kind"] == kind]
        counts = Counter((r["stage"], r["known"]) for r in mine)
        t.add_row(kind, f"{sum(r['known'] for r in mine)} / {sum(not r['known'] for r in mine)}",
                  *(f"{counts[(s, True)]} / {counts[(s, False)]}" for s in STAGES))
    return t


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", required=True, help="folder of the rendered drives")
    parser.add_argument("--kinds", default="kitti,robotcar")
    parser.add_argument("--seeds", default="1-10", help="e.g. 1-10 or 1,2,5 (tuning seeds only)")
    parser.add_argument("--config", default=None, help="mining TOML overlay")
    parser.add_argument("--json", default=None, help="write every object's row and each drive's figures here")
    args = parser.parse_args(argv)
    console = Console()
    rows, summaries = [], []
    for kind in args.kinds.split(","):
        for seed in parse_seeds(args.seeds):
            r, s = diagnose(kind, seed, SimpleNamespace(**vars(args)), console)
            rows += r
            summaries.append(s)
    console.print(table(rows))
    if args.json:
        path = Path(args.json)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps({"objects": rows, "drives": summaries}, indent=1))
        tmp.replace(path)


if __name__ == "__main__":
    main()
