"""The mutations that issue 15 found surviving, applied one at a time to a scratch copy of the
package; each must make its tests fail. Prints one line per mutation and exits 1 if any survives.

    .venv/bin/python tools/listed_mutations.py            # all
    .venv/bin/python tools/listed_mutations.py -k nms     # those whose name contains "nms"

Each entry: a name, the file, the exact source text and its replacement, and the tests to run.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutation:
    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


M = "fleetmine/mining/"
FAR_HEAD_TESTS = "tests/mining/test_front_far_head.py"
ASSOCIATION_TESTS = "tests/mining/test_association.py"
DETACHED_TESTS = "tests/mining/test_detached_rows.py"
THIN_TESTS = "tests/mining/test_thin.py"
NEAR_TESTS = "tests/mining/test_near_boxes.py"
B = M + "backend/"
LISTED = (
    Mutation("selection: pairwise penalty deleted", B + "selection.py",
             "q[np.ix_(present, present)] += ctx.iou_submatrix(sub)", "pass",
             ("tests/mining/test_potentials.py",)),
    Mutation("association: Mahalanobis gate and minimum score removed", B + "association.py",
             "ok = ((d2 < config.gate_mahalanobis ** 2) & (lik > config.min_association_score)\n          & ",
             "ok = (", ("tests/mining/test_association.py",)),
    Mutation("association: mask-IoU gate removed", B + "association.py",
             "        if miou <= config.gate_mask_iou:\n            continue\n", "",
             ("tests/mining/test_association.py",)),
    Mutation("tracklets: online NMS removed", B + "tracklets.py",
             "        if self.config.nms:\n            self._suppress(frame.index)\n", "",
             ("tests/mining/test_potentials.py",)),
    Mutation("tracklets: the unary's time decay removed", B + "tracklet_steps.py",
             "total += math.exp(-abs(t - f.frame) / s.tau) * (", "total += (",
             ("tests/mining/test_potentials.py",)),
    Mutation("tracklets: allowed_hole forced to 1", B + "tracklet_steps.py",
             "return min(config.max_hole, max(1, round(config.hole_ratio * n_inliers)))", "return 1",
             ("tests/mining/test_potentials.py", "tests/mining/test_tracklets.py")),
    Mutation("merging: the depth gate's z^2 term removed", B + "merging.py",
             "dep = config.link_depth_m[0] + config.link_depth_m[1] * z * z + slack[1]",
             "dep = config.link_depth_m[0] + slack[1]", ("tests/mining/test_merging.py",)),
    Mutation("merging: backward extrapolation removed", B + "merging.py",
             "cost = min(forward, backward)", "cost = forward", ("tests/mining/test_merging.py",)),
    Mutation("evaluation: HOTA / AssA the max over IoU thresholds", M + "evaluation.py",
             "out = {k: float(np.mean(hota[k]))", "out = {k: float(np.max(hota[k]))",
             ("tests/mining/test_evaluation.py",)),
    Mutation("evaluation: ignore-region rule inverted", M + "evaluation.py",
             "keep = ~inside | matched", "keep = inside | matched", ("tests/mining/test_evaluation.py",)),
    Mutation("evaluation: track-recall IoU 0.5 -> 0.3", M + "evaluation.py",
             "def track_recall(seq: Sequence, *, iou: float = 0.5,", "def track_recall(seq: Sequence, *, iou: float = 0.3,",
             ("tests/mining/test_evaluation.py",)),
    Mutation("ledger: the epoch guard a no-op", "fleetmine/fleet/ledger_sql.py",
             "_GUARD = \"log_id = ? AND owner = ? AND epoch = ? AND state = 'running'\"",
             "_GUARD = \"log_id = ? AND owner = ? AND (epoch = ? OR 1 = 1) AND state = 'running'\"",
             ("tests/fleet/test_ledger.py",)),
    Mutation("passthrough: chunk end time = start time", "fleetmine/core/mcapchunks.py",
             "start, end = min(p.log_time_ns for p in pending), max(p.log_time_ns for p in pending)",
             "start = end = min(p.log_time_ns for p in pending)",
             ("tests/core/test_mcapchunks.py", "tests/ingest/test_check_integrity.py")),
    Mutation("far head: decoded centres without the sub-cell offset", M + "frontend/far_head.py",
             "cx, cy = (xs + 0.5 + output[3, ys, xs]) * STRIDE, (ys + 0.5 + output[4, ys, xs]) * STRIDE",
             "cx, cy = (xs + 0.5) * STRIDE, (ys + 0.5) * STRIDE", (FAR_HEAD_TESTS,)),
    Mutation("far head: peaks without the local-maximum test", M + "frontend/far_head.py",
             "peaks = (heat >= min_score) & (heat >= cv2.dilate(heat, np.ones((3, 3), np.uint8)))",
             "peaks = heat >= min_score", (FAR_HEAD_TESTS,)),
    Mutation("far head: box pixels at any depth", M + "frontend/far_head.py",
             "near = np.isfinite(depth) & (np.abs(depth - z) <= c.depth_tol * z)", "near = np.isfinite(depth)",
             (FAR_HEAD_TESTS,)),
    Mutation("far head: the depth range not checked", M + "frontend/far_head.py",
             "            if not (c.near_min_depth_m or c.min_depth_m) <= z <= c.max_depth_m:\n                continue\n", "",
             (FAR_HEAD_TESTS,)),
    Mutation("far head training: ignored boxes in the loss", M + "train_far_head.py",
             "        weight[r0:r1, c0:c1] = 0.0\n", "", (FAR_HEAD_TESTS,)),
    Mutation("far head training: flipped crops keep their boxes", M + "train_far_head.py",
             "            b[:, [0, 2]] = width - b[:, [2, 0]]", "            pass", (FAR_HEAD_TESTS,)),
    Mutation("far head: learned boxes not deduplicated", M + "frontend/far_proposals.py",
             "        return _uncovered(built, existing, c.dedupe_iou)", "        return built", (FAR_HEAD_TESTS,)),
    Mutation("far head: the horizon ignores the plane's tilt", M + "frontend/far_head.py",
             "    return float(c.cy - n[2] * c.fy / n[1])", "    return float(c.cy)", (FAR_HEAD_TESTS,)),
    Mutation("likelihood cap: the disparity setting ignored", B + "association.py",
             "    if config.likelihood_cap_disparity_px <= 0 or context.frame.baseline <= 0:", "    if True:",
             (ASSOCIATION_TESTS,)),
    Mutation("likelihood cap: the prior left out of the reference", B + "association.py",
             "np.linalg.det(cov[[0, 2]][:, [0, 2]] + context.cov_prior * np.eye(2))", "np.linalg.det(cov[[0, 2]][:, [0, 2]])",
             (ASSOCIATION_TESTS,)),
    Mutation("likelihood cap: no lower bound", B + "association.py",
             "        context._cap_det = max(det, config.likelihood_cap_min_det)", "        context._cap_det = det",
             (ASSOCIATION_TESTS,)),
    Mutation("config digest: the weights files not hashed", M + "config.py",
             '"weights": weights}', '"weights": {}}', ("tests/mining/test_config.py",)),
    Mutation("config digest: the far head's file counted when the head is off", M + "frontend/frame.py",
             "        if self.far_proposals.enabled and self.far_head.enabled:",
             "        if True:", ("tests/mining/test_config.py",)),
    Mutation("janitor: a failed job's attempts kept", "fleetmine/fleet/janitor.py",
             "    for job in ledger.jobs(JobState.FAILED, limit=limit):", "    for job in []:",
             ("tests/fleet/test_parts.py",)),
    Mutation("janitor: a failed job's attempts deleted at any epoch", "fleetmine/fleet/janitor.py",
             "                if epoch.isdigit() and int(epoch) <= job.epoch:", "                if True:",
             ("tests/fleet/test_parts.py",)),
    Mutation("likelihood cap: no upper bound", B + "association.py",
             "            context._cap_det = min(context._cap_det, config.likelihood_max_det)", "            pass",
             (ASSOCIATION_TESTS,)),
    Mutation("detached rows: runs below the main part dropped too", M + "frontend/observations.py",
             "    return _tight(crop[top:], mask.x0, mask.y0 + top, mask.image_size)",
             "    return _tight(crop[top:runs.last(runs.main) + 1], mask.x0, mask.y0 + top, mask.image_size)",
             (DETACHED_TESTS,)),
    Mutation("detached runs: a dense run dropped", M + "frontend/observations.py",
             "\n                    and self.mass[run] < max_fill * self.typical * (self.ends[run] - self.starts[run] + 1))",
             ")", (DETACHED_TESTS,)),
    Mutation("detached runs: a large share dropped", M + "frontend/observations.py",
             "        return bool(self.mass[run] < max_share * self.mass.sum()\n", "        return bool(True\n",
             (DETACHED_TESTS,)),
    Mutation("detached rows: the gap not scaled by the focal length", M + "frontend/proposals.py",
             "gap=max(1, int(round(c.detached_gap_px * frame.calibration.fx / F_REF)))",
             "gap=max(1, c.detached_gap_px)", (DETACHED_TESTS,)),
    Mutation("detached columns: only the left side cut", M + "frontend/observations.py",
             "    while hi < len(runs.mass) - 1 and not runs.sparse(hi + 1, max_share, max_fill):\n        hi += 1\n",
             "    hi = len(runs.mass) - 1\n", (DETACHED_TESTS,)),
    Mutation("detached columns: the setting ignored", M + "frontend/observations.py",
             " if self.sides else mask", " if False else mask", (DETACHED_TESTS,)),
    Mutation("near boxes: the confirmed-proposal rule removed", M + "frontend/far_proposals.py",
             "kept = [o for o, part in zip(kept, inside, strict=True) if not part]", "kept = list(kept)", (NEAR_TESTS,)),
    Mutation("near boxes: the far range's dedupe used", M + "frontend/far_proposals.py",
             "return _uncovered(kept, existing, c.near_dedupe_iou)", "return _uncovered(kept, existing, c.dedupe_iou)", (NEAR_TESTS,)),
    Mutation("near boxes: the width limit ignored", M + "frontend/far_proposals.py",
             "(c.near_max_width_m <= 0 or", "(True or", (NEAR_TESTS,)),
    Mutation("near boxes: the score limit ignored", M + "frontend/far_proposals.py",
             "if o.score >= c.near_min_score", "if True", (NEAR_TESTS,)),
    Mutation("near boxes: pixel sets keep the far range only", M + "frontend/far_head.py",
             "if not (c.near_min_depth_m or c.min_depth_m) <= z", "if not c.min_depth_m <= z", (NEAR_TESTS,)),
    Mutation("thin: the halves rule ignored", M + "frontend/thin.py",
             "if halves and len(per_row) >= 4:", "if False:", (THIN_TESTS,)),
    Mutation("thin: the gain over the whole box not required", M + "frontend/thin.py",
             "and contrast >= config.min_gain * whole", "", (THIN_TESTS,)),
    Mutation("thin: no texture check", M + "frontend/thin.py",
             "and contrast >= config.min_texture_ratio * texture", "", (THIN_TESTS,)),
    Mutation("thin: no padding", M + "frontend/thin.py",
             "a, b = max(a - config.pad_px, x0), min(b + config.pad_px, x1)", "pass", (THIN_TESTS,)),
    Mutation("thin: the points outside the band kept", M + "frontend/thin.py",
             "points = np.ascontiguousarray(pts[inside])", "points = pts", (THIN_TESTS,)),
    Mutation("thin: the position not from the band's points", M + "frontend/thin.py",
             "points=points, position=position, footpoint=footpoint, covariance=covariance)", "points=points)",
             (THIN_TESTS,)),
    Mutation("thin: sensor depth narrowed too", M + "frontend/thin.py",
             "if not config.enabled or frame.baseline <= 0:", "if not config.enabled:", (THIN_TESTS,)),
    Mutation("thin: the near range narrowed too", M + "frontend/thin.py",
             "and z >= config.min_depth_m", "", (THIN_TESTS,)),
    Mutation("thin: the front end does not apply it", M + "frontend/frame.py",
             "observations = narrow_thin(observations, data, self.config.thin)", "pass", (THIN_TESTS,)),
)


def run(mutation: Mutation, python: str) -> tuple[bool, str]:
    """(killed, detail) for one mutation applied to a scratch copy of the repository."""
    with tempfile.TemporaryDirectory(prefix="fleetmine-mutation-") as tmp:
        root = Path(tmp) / "repo"
        for part in ("fleetmine", "tests", "samples", "pyproject.toml"):
            src = REPO / part
            if src.is_dir():
                shutil.copytree(src, root / part, ignore=shutil.ignore_patterns("__pycache__", "node_modules"))
            elif src.exists():
                shutil.copy2(src, root / part)
        target = root / mutation.path
        text = target.read_text()
        if text.count(mutation.old) != 1:
            return False, f"source text not found once in {mutation.path}: the list is out of date"
        target.write_text(text.replace(mutation.old, mutation.new))
        env = {**os.environ, "PYTHONPATH": str(root), "FLEETMINE_REAL_DATA": str(REPO.parent / "shared" / "data" / "real")}
        proc = subprocess.run([python, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *mutation.tests],
                              cwd=root, env=env, capture_output=True, text=True)
        last = (proc.stdout.strip().splitlines() or [""])[-1]
        return proc.returncode == 1, last


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-k", default="", help="run only mutations whose name contains this text")
    args = parser.parse_args(argv)
    survived = 0
    for mutation in LISTED:
        if args.k and args.k not in mutation.name:
            continue
        killed, detail = run(mutation, sys.executable)
        survived += not killed
        print(f"{'killed  ' if killed else 'SURVIVED'} {mutation.name:<55} {detail}", flush=True)
    return 1 if survived else 0


if __name__ == "__main__":
    raise SystemExit(main())
