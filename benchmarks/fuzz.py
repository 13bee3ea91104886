"""Byte-level fuzzing of every reader: counts and outcomes per reader (tests/fuzz/fuzz_harness.py).

    PYTHONPATH=$PWD python benchmarks/fuzz.py [--count 10000] [--seed 0] [--only mcap,png]

Prints one line per reader (inputs, seconds, outcome counts) and the first case of each failure
kind; exits 1 if any input crashed, hung, ran out of memory or left a partial output.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1] / "tests"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000,
                        help="inputs per reader (1,000 by default, for `make bench`; the campaign is 10,000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", default="", help="comma-separated reader names")
    parser.add_argument("--time-limit", type=float, default=10.0, help="seconds per input")
    parser.add_argument("--memory-mb", type=int, default=1024, help="memory per input above the start")
    args = parser.parse_args()
    sys.path[:0] = [str(TESTS / "fuzz"), str(TESTS / "ingest")]
    sys.modules["ingest_builders"] = __import__("builders")
    from fuzz_harness import campaign
    from fuzz_targets import TARGETS

    names = [n for n in args.only.split(",") if n] or list(TARGETS)
    failed = False
    with tempfile.TemporaryDirectory(prefix="fleetmine-fuzz-") as tmp:
        for name in names:
            target = TARGETS[name]
            folder = Path(tmp) / name
            folder.mkdir()
            (folder / "seed").mkdir()
            seed_input = target.build(folder / "seed")
            result = campaign(target, seed_input, folder / "work", count=args.count, seed=args.seed,
                              time_limit_s=args.time_limit, memory_mb=args.memory_mb)
            print(result.line(), flush=True)
            for outcome, example in result.examples.items():
                print(f"  first {outcome}: {example}", flush=True)
            failed |= bool(result.failures)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
