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

The tracker's and the session's internals are observed by wrapping ``TrackletTracker.update`` /
``finish`` and ``MiningSession.finish`` for the run (this script only).
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from mining_kinds import FAR_BAND, FRAMES, _band, make_drive, parse_seeds
from rich.console import Console
from rich.table import Table

STAGES = ("recalled", "no proposal", "proposal, no tracklet", "tracklet, not selected", "fragmented",
          "selected, box lost")


class _Observer:
    """Collects the exported tracklets and the finished session of one mining run."""

    def __init__(self) -> None:
        from fleetmine.mining.backend import session

        self.module = session
        self.tracklets: list = []
        self.session = None
        self._saved = (session.TrackletTracker.update, session.TrackletTracker.finish, session.MiningSession.finish)

    def __enter__(self) -> _Observer:  # noqa: PYI034 (a script-local helper)
        update, finish, session_finish = self._saved
        observer = self

        def t_update(tracker, frame, observations):
            out = update(tracker, frame, observations)
            observer.tracklets.extend(out)
            return out

        def t_finish(tracker):
            out = finish(tracker)
            observer.tracklets.extend(out)
            return out

        def s_finish(sess):
            out = session_finish(sess)
            observer.session = sess
            return out

        self.module.TrackletTracker.update, self.module.TrackletTracker.finish = t_update, t_finish
        self.module.MiningSession.finish = s_finish
        return self

    def __exit__(self, *exc) -> None:
        (self.module.TrackletTracker.update, self.module.TrackletTracker.finish,
         self.module.MiningSession.finish) = self._saved


def _per_frame(tracklets, frames_of=None) -> dict[int, list]:
    out: dict[int, list] = {}
    for tr in tracklets:
        for t, f in tr.frames.items():
            if frames_of is None or t in frames_of.get(tr.id, ()):
                out.setdefault(t, []).append((tr.id, f.box))
    return out


def _coverage(frames, boxes, per_frame) -> tuple[int, int]:
    """(frames covered by the best single id, frames covered by any) at box IoU >= 0.5."""
    from fleetmine.core.geometry import box_iou_matrix

    counts: Counter = Counter()
    union = 0
    for t, g in zip(frames, boxes, strict=True):
        entries = per_frame.get(t, [])
        if not entries:
            continue
        ious = box_iou_matrix(np.array([g]), np.array([e[1] for e in entries], float).reshape(-1, 4))[0]
        hit = {entries[j][0] for j in np.flatnonzero(ious >= 0.5)}
        union += bool(hit)
        counts.update(hit)
    return max(counts.values(), default=0), union


def diagnose(kind: str, seed: int, args, console: Console) -> tuple[list[dict], dict]:
    from fleetmine.mining import load_config, mine_recording
    from fleetmine.mining.evaluation import (
        _gt_frames_by_track,
        evaluate_sequence,
        track_recall,
    )
    from fleetmine.mining.evaluation_io import load_sequence

    mcap, gt = make_drive(kind, FRAMES[kind], seed, "full", "default", Path(args.work), console)
    start = time.perf_counter()
    with _Observer() as seen:
        res = mine_recording(mcap, mcap.parent / "mined", config=load_config(args.config), overwrite=True,
                             keep_proposals=True)
    seconds = time.perf_counter() - start
    seq = load_sequence(res.sidecar, gt)
    band = _band(seq, *FAR_BAND)
    selected = [item.tracklet for item in seen.session._selected.values()]
    selected_frames = {item.tracklet.id: set(item.unary) for item in seen.session._selected.values()}
    proposals = {t: [(k, b) for k, b in enumerate(boxes)] for t, boxes in res.proposal_boxes.items()}
    tracklets = _per_frame(seen.tracklets)
    chosen = _per_frame(selected, selected_frames)
    predicted = {t: [(int(i), b) for i, b in zip(p.ids, p.boxes, strict=True)] for t, p in enumerate(seq.pred)}
    rows = []
    for tid, visible in _gt_frames_by_track(band).items():
        if len(visible) < 5:
            continue
        frames = [t for t, _ in visible]
        boxes = [tuple(map(float, band.gt[t].boxes[r])) for t, r in visible]
        need = 0.5 * len(frames)
        prop = _coverage(frames, boxes, proposals)[1]
        trk, sel, (fin, fin_any) = (_coverage(frames, boxes, tracklets)[0], _coverage(frames, boxes, chosen)[0],
                                    _coverage(frames, boxes, predicted))
        if fin >= need:
            stage = "recalled"
        elif prop < need:
            stage = "no proposal"
        elif trk < need:
            stage = "proposal, no tracklet"
        elif sel < need:
            stage = "tracklet, not selected"
        elif fin_any >= need:
            stage = "fragmented"
        else:
            stage = "selected, box lost"
        track = seq.gt_tracks.get(tid)
        widths = [b[2] - b[0] for b in boxes]
        rows.append({"kind": kind, "seed": seed, "track": tid, "cls": track.cls if track else "unknown",
                     "known": bool(track and track.known), "frames": len(frames), "stage": stage,
                     "width_px": float(np.median(widths)), "proposal_frames": prop})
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
