"""Re-evaluate mined RGB-D benchmark drives without mining again: per seed and per seed group.

    .venv/bin/python benchmarks/mining_rgbd_eval.py --work /tmp/fleetmine-bench-mining [--suffix _ideal]

Reads ``<work>/rgbd_full_30f_s<seed><suffix>/{mined/drive.tracks.mcap,gt}`` as ``benchmarks/mining.py
--per-kind --kinds rgbd`` leaves them and prints, per seed, track recall within 10 m, within 10 m and
the depth field of view, < 30 m and HOTA (``mining_kinds.evaluate``), then the mean / pooled / worst
of the tuning seeds (1-4 before issue 12's last session, 1-10 since), the held-out seeds 11-25 (and
their parts 11-15, 16-25) and 11-35.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mining_kinds import COLUMNS, _fmt, _summary, evaluate

GROUPS = {"tuning 1-4": range(1, 5), "tuning 1-10": range(1, 11), "held-out 11-15": range(11, 16),
          "held-out 16-25": range(16, 26), "held-out 11-25": range(11, 26), "held-out 11-35": range(11, 36)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--suffix", default="", help="drive folder suffix (e.g. _ideal for --depth-sensor ideal)")
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args(argv)
    console = Console(width=200)
    results = {}
    for seed in sorted({s for g in GROUPS.values() for s in g}):
        root = args.work / f"rgbd_full_{args.frames}f_s{seed}{args.suffix}"
        sidecar = root / "mined" / "drive.tracks.mcap"
        if sidecar.is_file():
            results[seed] = evaluate("rgbd", seed, seed <= 10, sidecar, root / "gt", 0.0)
    cols = [c for c in COLUMNS if "30-60" not in c[0]]
    t = Table("seeds", *(c for c, _ in cols), "HOTA", title=f"RGB-D drives under {args.work} ({args.suffix or 'xtion'})")
    for seed, r in results.items():
        t.add_row(str(seed), *(_fmt(getattr(r, f)) for _, f in cols), f"{r.hota:.3f}")
    for name, seeds in GROUPS.items():
        rs = [results[s] for s in seeds if s in results]
        if not rs:
            continue
        sums = [_summary([getattr(r, f) for r in rs]) for _, f in cols]
        t.add_row(f"{name} mean ({len(rs)})", *(s[0] for s in sums), f"{sum(r.hota for r in rs) / len(rs):.3f}")
        t.add_row(f"{name} worst", *(s[1] for s in sums), f"{min(r.hota for r in rs):.3f}")
    console.print(t)
    return 0


if __name__ == "__main__":
    sys.exit(main())
