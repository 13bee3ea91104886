"""Where mining loses the RGB-D objects within the sensor's range: stage by stage, per seed.

    .venv/bin/python benchmarks/mining_rgbd_diagnose.py --work /tmp/bench --seeds 1-10 [--suffix _ideal]
        [--config my.toml] [--cache /tmp/cache] [--json out.json]

Reads ``<work>/rgbd_full_30f_s<seed><suffix>/{drive.mcap,gt}`` as ``benchmarks/mining.py --per-kind
--kinds rgbd`` leaves them (rendering the missing ones the same way; ``--suffix _ideal`` for
``--depth-sensor ideal``), runs the front end
once per drive (``--cache``: its observations are kept on disk, keyed by the front-end
configuration, so back-end-only changes re-run in seconds) and the back end with every exported
tracklet and every selection recorded. Prints per seed: recall within 10 m and in the depth view
(``mining_kinds.evaluate``), HOTA and its parts (DetRe, DetPr, AssA, LocA), and, for every missed
object of the two groups, the first stage at which it is lost. For a GT object's eligible frames
(visible, < 10 m; "view": also >= half inside the depth sensor's field of view) a stage *covers* a
frame when it holds a box of IoU >= 0.5 with the GT box there:

* ``proposal``  no observation (proposal) covers >= 50 % of the frames;
* ``tracklet``  the exported tracklets (union) cover < 50 %;
* ``selected``  the selected frames of the selected tracklets (union) cover < 50 %;
* ``fragmented`` the final tracks (union) cover >= 50 %, but no single track does;
* ``merged``    the selected tracklets do, the final tracks (union) do not.

Also per missed object: the share of the GT box with (filled) depth, its best proposal IoU, distance.
Tuning seeds only (1-10): the held-out seeds are the lead's.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import pickle
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mining_diagnosis_common import (  # noqa: E402
    capture_internals,
    coverage,
    eligible_frames,
    first_lost,
    predicted_boxes_by_frame,
    proposal_boxes_by_frame,
    selected_boxes_by_frame,
    tracklet_boxes_by_frame,
)
from mining_kinds import _fmt, _image_size, _in_depth_view, evaluate, make_drive, parse_seeds  # noqa: E402
from rich.console import Console  # noqa: E402

from fleetmine.core.mcapio import RecordingReader  # noqa: E402
from fleetmine.mining import load_config  # noqa: E402
from fleetmine.mining import pipeline  # noqa: E402
from fleetmine.mining.evaluation import box_iou_matrix, evaluate_sequence  # noqa: E402
from fleetmine.mining.evaluation_io import load_sequence  # noqa: E402
from fleetmine.mining.frontend.frame import FrontEndConfig  # noqa: E402

RANGE_M = 10.0
STAGES = ("proposal", "tracklet", "selected", "merged", "fragmented")


def _strip(frame):
    """FrameData without the pixel arrays (the back end reads calibration and pose only)."""
    small = np.zeros((1, 1), np.float32)
    return dataclasses.replace(frame, image=np.zeros((1, 1, 3), np.uint8), depth=small,
                               points=np.zeros((1, 1, 3), np.float32), ground_map=None)


def front_end(mcap: Path, config, cache: Path | None) -> tuple[list, list[str], list[np.ndarray]]:
    """(stripped items, classes, per-frame valid-depth masks) of a drive, cached by front-end config."""
    fe = FrontEndConfig.from_mapping(config.frontend)
    key = hashlib.sha1((str(mcap.resolve()) + repr(fe)).encode()).hexdigest()[:16]
    path = cache / f"{key}.pkl" if cache is not None else None
    if path is not None and path.is_file():
        return pickle.loads(path.read_bytes())
    with RecordingReader(mcap) as reader:
        classes: list[str] = []
        items, valid = [], []
        for frame, obs in pipeline._frame_stream(reader, pipeline.detect_sensors(reader, None), fe, {}, {}, classes, []):
            valid.append(np.isfinite(frame.depth))
            items.append((_strip(frame), obs))
    out = (items, classes, valid)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(pickle.dumps(out))
        tmp.rename(path)
    return out


def back_end(items, classes, config, out: Path):
    """(sidecar, capture) of the back end over the items, with its internals captured."""
    with capture_internals() as capture:
        result = pipeline.mine_frames(iter(items), out, recording="drive", source=str(out), config=config,
                                      classes=classes, overwrite=True)
    return result.sidecar, capture


# the first stage lost: (name, coverage, measure); each stage's frames may come from several ids
_STEPS = (("proposal", "proposal", "union"), ("tracklet", "tracklet", "union"), ("selected", "selected", "union"))


def stage_of_misses(seq, view_seq, items, capture, valid, min_frames: int = 5) -> list[dict]:
    """Per GT object eligible within 10 m (and in the depth view) and not recalled there: its stage."""
    props = {frame.index: np.asarray([o.box for o in obs], np.float64).reshape(-1, 4) for frame, obs in items}
    sources = {"proposal": proposal_boxes_by_frame(props), "tracklet": tracklet_boxes_by_frame(capture.exported),
               "selected": selected_boxes_by_frame(capture.session), "track": predicted_boxes_by_frame(seq)}
    rows = []
    for group, s in (("range", seq), ("view", view_seq)):
        for tid, frames in eligible_frames(s, RANGE_M, min_frames=min_frames).items():
            n = len(frames)
            cover = {k: coverage(src, s, frames) for k, src in sources.items()}
            if cover["track"].best >= 0.5 * n:
                continue  # recalled
            stage = first_lost(cover, 0.5 * n, _STEPS) or ("merged" if cover["track"].union < 0.5 * n
                                                          else "fragmented")
            best_iou, depth_share, dist = [], [], []
            for t, r in frames:
                gt_box = s.gt[t].boxes[r]
                p = props.get(t)
                best_iou.append(float(box_iou_matrix(gt_box[None], p)[0].max()) if p is not None and len(p) else 0.0)
                x0, y0, x1, y1 = (int(round(v)) for v in gt_box)
                box = valid[t][max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)]
                depth_share.append(float(box.mean()) if box.size else 0.0)
                dist.append(float(s.gt[t].distance[r]))
            track = seq.gt_tracks.get(tid)
            rows.append({"group": group, "gt_id": tid, "cls": track.cls if track else "?",
                         "known": bool(track.known) if track else False, "frames": n, "stage": stage,
                         **{f"{k}_share": round(c.union / n, 2) for k, c in cover.items()},
                         "best_single_track": round(cover["track"].best / n, 2),
                         "best_proposal_iou": round(float(np.median(best_iou)), 2),
                         "depth_share": round(float(np.median(depth_share)), 2),
                         "distance_m": round(float(np.median(dist)), 1)})
    return rows


def run(args: argparse.Namespace) -> dict:
    config = load_config(args.config)
    report: dict = {"seeds": {}, "misses": []}
    for seed in parse_seeds(args.seeds):
        root = Path(args.work) / f"rgbd_full_{args.frames}f_s{seed}{args.suffix}"
        if not (root / "drive.mcap").is_file():
            sensor = args.suffix.lstrip("_") or "xtion-pro-live"
            make_drive("rgbd", args.frames, seed, "full", "default", Path(args.work), Console(), sensor)
        items, classes, valid = front_end(root / "drive.mcap", config, args.cache)
        with tempfile.TemporaryDirectory() as tmp:
            sidecar, capture = back_end(items, classes, config, Path(tmp))
            result = evaluate("rgbd", seed, True, sidecar, root / "gt", 0.0)
            seq = load_sequence(sidecar, root / "gt")
            metrics = evaluate_sequence(seq).metrics
            view_seq = _in_depth_view(seq, RANGE_M, _image_size(root / "gt"))
            misses = stage_of_misses(seq, view_seq, items, capture, valid)
        n_tracks = len({int(i) for f in seq.pred for i in f.ids})
        report["seeds"][seed] = {"range_known": result.range_known, "range_unknown": result.range_unknown,
                                 "view_known": result.view_known, "view_unknown": result.view_unknown,
                                 "tracks": n_tracks, "proposals": sum(len(o) for _, o in items) / max(len(items), 1),
                                 **{k: round(float(metrics[k]), 3) for k in
                                    ("HOTA", "DetA", "AssA", "DetRe", "DetPr", "LocA")}}
        report["misses"] += [{"seed": seed, **m} for m in misses]
        r = report["seeds"][seed]
        print(f"seed {seed}: range known {_fmt(r['range_known'])} unknown {_fmt(r['range_unknown'])}, view known "
              f"{_fmt(r['view_known'])} unknown {_fmt(r['view_unknown'])}; HOTA {r['HOTA']:.3f} DetRe {r['DetRe']:.3f} "
              f"DetPr {r['DetPr']:.3f} AssA {r['AssA']:.3f} LocA {r['LocA']:.3f}; {n_tracks} tracks, "
              f"{r['proposals']:.1f} proposals/frame", flush=True)
        for m in misses:
            print("   miss", json.dumps(m), flush=True)
    seeds = report["seeds"].values()
    pooled = {k: [sum(s[k][0] for s in seeds), sum(s[k][1] for s in seeds)]
              for k in ("range_known", "range_unknown", "view_known", "view_unknown")}
    report["pooled"] = {**pooled, "HOTA_mean": round(float(np.mean([s["HOTA"] for s in seeds])), 4)}
    print("pooled:", json.dumps(report["pooled"]))
    stages = {k: sum(1 for m in report["misses"] if m["stage"] == k and m["group"] == "view") for k in STAGES}
    print("misses in the depth view by stage:", json.dumps(stages))
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", required=True)
    parser.add_argument("--seeds", default="1-10", help="tuning seeds, e.g. 1-10 or 1,3,5")
    parser.add_argument("--suffix", default="", help="drive folder suffix (_ideal for --depth-sensor ideal)")
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--config", default=None, help="mining config TOML overlaid on the defaults")
    parser.add_argument("--cache", type=Path, default=None, help="folder for cached front-end observations")
    parser.add_argument("--json", type=Path, default=None, help="write the report here")
    args = parser.parse_args(argv)
    if any(s > 10 for s in parse_seeds(args.seeds)):
        parser.error("RGB-D seeds above 10 are held out: diagnose on the tuning seeds 1-10 only.")
    report = run(args)
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
