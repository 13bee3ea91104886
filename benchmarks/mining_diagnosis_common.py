"""What the mining diagnosis scripts share (issue 12): one capture of the back end's internals and
one coverage of a GT object's eligible frames, stage by stage.

Used by ``mining_far_diagnosis.py`` (30-60 m), ``mining_near_diagnosis.py`` (< 30 m) and
``mining_rgbd_diagnose.py`` (RGB-D within 10 m). Each names its own stages and their order
(``first_lost``); the boxes a stage holds per frame and the coverage rule are the same for all:
a stage *covers* an eligible frame when one of its boxes there has IoU >= 0.5 with the GT box.

* ``capture_internals()``: while it is open, the pipeline's ``MiningSession`` keeps every tracklet
  the tracker exported (``Capture.exported``) and every hypothesis it held (``Capture.hypotheses``:
  the active tracklets after each frame, suppressed ones included, and the final pool);
* ``*_by_frame``: frame -> [(id, box)] of the proposals, tracklets, selected frames, final tracks;
* ``eligible_frames``: GT id -> [(frame, row)] of its visible frames in a distance band;
* ``coverage``: per eligible frame, the ids covering it; ``best`` (one id) and ``union`` counts.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

Boxes = dict[int, list[tuple[int, tuple]]]  # frame -> [(id, (x1, y1, x2, y2))]


@dataclass(eq=False)
class Capture:
    """The internals of the (last) mining session run inside ``capture_internals``."""

    session: object = None
    exported: list = field(default_factory=list)  # every tracklet TrackletTracker.update / finish returned
    hypotheses: dict = field(default_factory=dict)  # id -> tracklet: active after any frame, or in the final pool


@contextmanager
def capture_internals() -> Iterator[Capture]:
    """Patch ``pipeline.MiningSession`` for the block so that its sessions record into the Capture."""
    from fleetmine.mining import pipeline
    from fleetmine.mining.backend.session import MiningSession

    capture = Capture()

    class Capturing(MiningSession):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            capture.session, capture.exported, capture.hypotheses = self, [], {}
            update, finish = self.tracker.update, self.tracker.finish

            def _update(frame, observations):
                out = update(frame, observations)
                capture.exported.extend(out)
                return out

            def _finish():
                out = finish()
                capture.exported.extend(out)
                return out

            self.tracker.update, self.tracker.finish = _update, _finish

        def update(self, frame, observations) -> None:
            super().update(frame, observations)
            for tr in self.tracker.active:
                capture.hypotheses[tr.id] = tr

        def finish(self):
            result = super().finish()
            for tr in self._pool.values():
                capture.hypotheses[tr.id] = tr
            return result

    original = pipeline.MiningSession
    pipeline.MiningSession = Capturing
    try:
        yield capture
    finally:
        pipeline.MiningSession = original


def mine_captured(mcap: Path, config_path: str | None):
    """(result, capture, seconds) of mining ``mcap`` into ``mined/`` beside it, proposals kept."""
    from fleetmine.mining import load_config, pipeline

    config = load_config(config_path)
    with capture_internals() as capture:
        start = time.perf_counter()
        result = pipeline.mine_recording(mcap, mcap.parent / "mined", config=config, overwrite=True,
                                         keep_proposals=True)
        seconds = time.perf_counter() - start
    return result, capture, seconds


def tracklet_boxes_by_frame(tracklets: Iterable) -> Boxes:
    """Every frame box of the tracklets (hypotheses or exported), by frame."""
    out: Boxes = {}
    for tr in tracklets:
        for t, f in tr.frames.items():
            out.setdefault(t, []).append((tr.id, f.box))
    return out


def selected_boxes_by_frame(session) -> Boxes:
    """The boxes of the selected tracklets in the frames they were selected in (after finish)."""
    out: Boxes = {}
    for item in session._selected.values():
        for t in item.unary:
            if t in item.tracklet.frames:
                out.setdefault(t, []).append((item.tracklet.id, item.tracklet.frames[t].box))
    return out


def proposal_boxes_by_frame(proposals: Mapping[int, Sequence]) -> Boxes:
    """Frame -> proposal boxes, the proposal's index in its frame as its id."""
    return {t: list(enumerate(map(tuple, np.asarray(b, float).reshape(-1, 4)))) for t, b in proposals.items()}


def predicted_boxes_by_frame(seq) -> Boxes:
    """The final (predicted) tracks' boxes of an evaluation sequence, by frame."""
    return {t: list(zip(map(int, p.ids), map(tuple, p.boxes), strict=True)) for t, p in enumerate(seq.pred)}


def eligible_frames(seq, hi: float, lo: float | None = None, min_frames: int = 5) -> dict[int, list[tuple[int, int]]]:
    """GT id -> [(frame, row)] where it is visible and ``lo <= distance < hi`` m (no lower bound when
    ``lo`` is None), for the objects with >= ``min_frames`` such frames (in order of appearance)."""
    out: dict[int, list[tuple[int, int]]] = {}
    for t, gt in enumerate(seq.gt):
        for r, tid in enumerate(gt.ids):
            vis = gt.visible is None or bool(gt.visible[r])
            d = float(gt.distance[r]) if gt.distance is not None else np.nan
            if vis and d < hi and (lo is None or d >= lo):
                out.setdefault(int(tid), []).append((t, r))
    return {tid: frames for tid, frames in out.items() if len(frames) >= min_frames}


@dataclass(frozen=True, eq=False)
class Coverage:
    """Per eligible frame, the ids whose box covers the GT box there."""

    hits: list[set[int]]

    @property
    def best(self) -> int:
        """Frames covered by the best single id."""
        counts = Counter(i for h in self.hits for i in h)
        return max(counts.values(), default=0)

    @property
    def union(self) -> int:
        """Frames covered by any id."""
        return sum(1 for h in self.hits if h)

    def most_common(self) -> int | None:
        """The id covering most frames (the first seen among equals), None when none covers any."""
        counts = Counter(i for h in self.hits for i in h)
        return counts.most_common(1)[0][0] if counts else None


def coverage(boxes: Boxes, seq, frames: Sequence[tuple[int, int]], iou: float = 0.5) -> Coverage:
    """The coverage of one GT object's eligible ``frames`` [(frame, row)] by ``boxes`` at box IoU >= iou."""
    from fleetmine.core.geometry import box_iou_matrix

    hits = []
    for t, r in frames:
        items = boxes.get(t, [])
        if not items:
            hits.append(set())
            continue
        ious = box_iou_matrix(np.asarray([seq.gt[t].boxes[r]], float), np.asarray([b for _, b in items], float))[0]
        hits.append({i for (i, _), v in zip(items, ious, strict=True) if v >= iou})
    return Coverage(hits)


def first_lost(cover: Mapping[str, Coverage], need: float, steps: Sequence[tuple[str, str, str]]) -> str | None:
    """The first of ``steps`` (stage name, coverage key, "union" or "best") whose count is < ``need``."""
    for stage, key, measure in steps:
        if getattr(cover[key], measure) < need:
            return stage
    return None
