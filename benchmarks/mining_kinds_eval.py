"""Re-evaluate mined per-kind benchmark drives without mining again, per seed group, before / after.

    .venv/bin/python benchmarks/mining_kinds_eval.py --work AFTER [--before BEFORE] [--markdown]

Reads ``<work>/<kind>_full_<frames>f_s<seed>/{mined/drive.tracks.mcap,gt}`` as ``benchmarks/mining.py
--per-kind`` leaves them (one work folder per code version: mine the same drives into both, e.g.
with symlinked ``drive.mcap`` / ``gt``) and prints, per kind and seed group (tuning 1-10, the extra
stereo tuning seeds 31-50 of ``--tuning 31-50``, held-out 11-20, held-out 21-30 or 21-35 for RGB-D,
and all held-out seeds together), the mean over seeds of
each recall (pooled hits / eligible), the worst seed and the mean HOTA (``mining_kinds.evaluate``).
With ``--before`` each cell reads ``before -> after``. Seeds without a mined sidecar are skipped, and
each row says how many seeds it covers.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mining_kinds import COLUMNS, FRAMES, SeedResult, _summary, evaluate

GROUPS = {
    "kitti": {"tuning 1-10": range(1, 11), "tuning 31-50": range(31, 51), "held-out 11-20": range(11, 21),
              "held-out 21-30": range(21, 31), "held-out 11-30": range(11, 31)},
    "robotcar": {"tuning 1-10": range(1, 11), "tuning 31-50": range(31, 51), "held-out 11-20": range(11, 21),
                 "held-out 21-30": range(21, 31), "held-out 11-30": range(11, 31)},
    "rgbd": {"tuning 1-10": range(1, 11), "held-out 11-25": range(11, 26), "held-out 26-35": range(26, 36),
             "held-out 11-35": range(11, 36)},
}
STEREO_COLUMNS = tuple(c for c in COLUMNS if "range" not in c[0] and "view" not in c[0])
RGBD_COLUMNS = tuple(c for c in COLUMNS if "30-60" not in c[0])


def load(work: Path, kind: str) -> dict[int, SeedResult]:
    results = {}
    for seed in sorted({s for g in GROUPS[kind].values() for s in g}):
        root = work / f"{kind}_full_{FRAMES[kind]}f_s{seed}"
        sidecar = root / "mined" / "drive.tracks.mcap"
        if sidecar.is_file():
            results[seed] = evaluate(kind, seed, seed <= 10 or (kind != "rgbd" and seed > 30), sidecar, root / "gt", 0.0)
    return results


def group_cells(results: dict[int, SeedResult], seeds: range, columns) -> tuple[list[str], list[str], int] | None:
    """(mean cells + HOTA, worst cells + HOTA, seeds covered) of one seed group."""
    rs = [results[s] for s in seeds if s in results]
    if not rs:
        return None
    sums = [_summary([getattr(r, f) for r in rs]) for _, f in columns]
    hotas = [r.hota for r in rs]
    return ([s[0] for s in sums] + [f"{np.mean(hotas):.3f}"], [s[1] for s in sums] + [f"{min(hotas):.3f}"], len(rs))


def rows(kind: str, after: dict[int, SeedResult], before: dict[int, SeedResult] | None) -> list[list[str]]:
    columns = RGBD_COLUMNS if kind == "rgbd" else STEREO_COLUMNS
    out = []
    for name, seeds in GROUPS[kind].items():
        a = group_cells(after, seeds, columns)
        if a is None:
            continue
        b = group_cells(before, seeds, columns) if before is not None else None
        for label, index in (("mean", 0), ("worst", 1)):
            cells = a[index] if b is None else [f"{x} -> {y}" for x, y in zip(b[index], a[index], strict=True)]
            out.append([kind, f"{name} {label} ({a[2]})", *cells])
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, required=True, help="work folder of the code measured (after)")
    parser.add_argument("--before", type=Path, default=None, help="work folder of the baseline code")
    parser.add_argument("--kinds", default="kitti,robotcar,rgbd")
    parser.add_argument("--markdown", action="store_true", help="print Markdown tables instead of rich ones")
    args = parser.parse_args(argv)
    console = Console(width=220)
    for kind in args.kinds.split(","):
        if kind not in GROUPS:
            parser.error(f"unknown kind {kind!r} (choose from {', '.join(GROUPS)})")
        columns = RGBD_COLUMNS if kind == "rgbd" else STEREO_COLUMNS
        header = ["kind", "seeds", *(c for c, _ in columns), "HOTA"]
        body = rows(kind, load(args.work, kind), load(args.before, kind) if args.before else None)
        if args.markdown:
            print("| " + " | ".join(header) + " |\n|" + "---|" * len(header))
            for row in body:
                print("| " + " | ".join(row) + " |")
            print()
        else:
            t = Table(*header, title=f"{kind}: {args.work}" + (f" against {args.before}" if args.before else ""))
            for row in body:
                t.add_row(*row)
            console.print(t)
    return 0


if __name__ == "__main__":
    sys.exit(main())
