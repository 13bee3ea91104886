"""Byte-level fuzzing of fleetmine's readers (registered as module ``fuzz_harness`` by conftest.py).

Each target builds one small valid input (a file or a folder tree), then every case copies it,
damages one file of it with seeded mutations (bit flips, interesting bytes, overwritten, deleted,
duplicated or inserted spans, truncation) and runs the reader on it. The outcome of a case is
``ok``, ``error:<FleetmineError subclass>`` or a failure: ``crash:<exception type>`` (anything
else raised), ``died`` (the process ended, e.g. a segfault), ``hang`` (over the per-input time
limit), ``memory`` (over the memory limit) or ``partial`` (an output file left behind by a
failed run). Cases run in a forked child with an address-space limit; the parent enforces the
time limit and restarts the child after a hang or a death, so one bad case never stops a campaign.
"""

from __future__ import annotations

import multiprocessing
import random
import resource
import shutil
import time
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fleetmine.core.errors import FleetmineError

FAILURES = ("crash", "died", "hang", "memory", "partial")
INTERESTING = (0x00, 0x01, 0x7F, 0x80, 0xFF)


@dataclass(frozen=True, kw_only=True)
class Target:
    """``build(folder)`` makes the valid input and returns its path; ``run(input, out_dir)`` reads
    it (writing only under ``out_dir``); ``pick`` chooses the file of a tree to damage."""

    name: str
    build: Callable[[Path], Path]
    run: Callable[[Path, Path], None]
    pick: Callable[[list[Path], random.Random], Path] | None = None


@dataclass(kw_only=True)
class Campaign:
    target: str
    count: int
    seed: int
    outcomes: Counter[str] = field(default_factory=Counter)
    examples: dict[str, str] = field(default_factory=dict)  # first case and message per failure outcome
    seconds: float = 0.0
    slowest_s: float = 0.0
    slowest_case: int = -1

    @property
    def failures(self) -> dict[str, int]:
        return {k: v for k, v in self.outcomes.items() if k.split(":")[0] in FAILURES}

    def line(self) -> str:
        parts = ", ".join(f"{k} {v}" for k, v in sorted(self.outcomes.items()))
        return (f"{self.target}: {self.count} inputs (seed {self.seed}) in {self.seconds:.1f} s, slowest "
                f"{self.slowest_s:.2f} s (case {self.slowest_case}): {parts}")


def mutate(data: bytes, rng: random.Random) -> bytes:
    """One to eight seeded byte-level mutations of ``data`` (or one truncation)."""
    buf = bytearray(data)
    if not buf or rng.random() < 0.25:
        return bytes(buf[: rng.randrange(len(buf) + 1)])
    for _ in range(rng.randint(1, 8)):
        if not buf:
            break
        op, pos = rng.randrange(6), rng.randrange(len(buf))
        span = rng.randint(1, min(64, len(buf) - pos))
        if op == 0:
            buf[pos] ^= 1 << rng.randrange(8)
        elif op == 1:
            buf[pos] = rng.choice(INTERESTING)
        elif op == 2:
            buf[pos:pos + span] = bytes(rng.randrange(256) for _ in range(span))
        elif op == 3:
            del buf[pos:pos + span]
        elif op == 4:
            buf[pos:pos] = buf[pos:pos + span]
        else:  # a 4- or 8-byte little-endian length/offset field set to something large
            width = rng.choice((4, 8))
            buf[pos:pos + width] = rng.choice((0xFFFFFFFF, 0x7FFFFFFF, 1 << 31, 1 << 20)).to_bytes(8, "little")[:width]
    return bytes(buf)


def _files(root: Path) -> list[Path]:
    return [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())


def make_case(seed_input: Path, case_dir: Path, rng: random.Random, target: Target) -> Path:
    """A damaged copy of ``seed_input`` under ``case_dir``; the copy's path."""
    if case_dir.exists():
        shutil.rmtree(case_dir)
    case_dir.mkdir(parents=True)
    dst = case_dir / seed_input.name
    if seed_input.is_file():
        shutil.copyfile(seed_input, dst)
    else:
        shutil.copytree(seed_input, dst)
    files = _files(dst)
    victim = target.pick(files, rng) if target.pick is not None else rng.choice(files)
    victim.write_bytes(mutate(victim.read_bytes(), rng))
    return dst


def run_case(target: Target, seed_input: Path, work: Path, seed: int, index: int) -> tuple[str, str]:
    """(outcome, detail) of case ``index``; never raises for the reader's trouble."""
    rng = random.Random(f"{target.name}:{seed}:{index}")
    case = make_case(seed_input, work / "case", rng, target)
    out = work / "out"
    if out.exists():
        shutil.rmtree(out)
    out.mkdir()
    try:
        target.run(case, out)
        outcome, detail = "ok", ""
    except FleetmineError as err:
        outcome, detail = f"error:{type(err).__name__}", str(err)[:300]
        left = [p.name for p in out.rglob("*")]
        if left:
            outcome, detail = "partial", f"{detail} / left behind: {left}"
    except MemoryError:
        outcome, detail = "memory", traceback.format_exc(limit=-3)
    except Exception as err:  # noqa: BLE001 - what the fuzzer looks for
        outcome, detail = f"crash:{type(err).__name__}", "".join(traceback.format_exception(err, limit=-4))[-1500:]
    return outcome, detail


def _limit_memory(extra_mb: int) -> None:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmSize:"):
            now = int(line.split()[1]) * 1024
            resource.setrlimit(resource.RLIMIT_AS, (now + extra_mb * (1 << 20), resource.RLIM_INFINITY))
            return


def _quiet() -> None:
    """The readers' warnings (logging) and C libraries' complaints (libpng on fd 2) are expected."""
    import logging
    import os

    logging.disable(logging.CRITICAL)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    os.close(devnull)


def _single_threaded() -> None:
    """OpenCV's thread pool does not survive a fork (a decode may wait forever on the parent's
    workers): the forked child decodes on its own thread."""
    import sys

    if "cv2" in sys.modules:
        sys.modules["cv2"].setNumThreads(0)


def _child(conn: Any, target: Target, seed_input: Path, work: Path, seed: int, start: int, count: int,
           memory_mb: int) -> None:
    _quiet()
    _single_threaded()
    _limit_memory(memory_mb)
    for index in range(start, count):
        conn.send(("start", index))
        t0 = time.perf_counter()
        outcome, detail = run_case(target, seed_input, work, seed, index)
        conn.send(("done", index, outcome, detail, time.perf_counter() - t0))
    conn.send(("end",))


def campaign(target: Target, seed_input: Path, work: Path, *, count: int, seed: int = 0,
             time_limit_s: float = 10.0, memory_mb: int = 1024) -> Campaign:
    """Run ``count`` cases of ``target`` (case i is the same for a given seed on every run)."""
    ctx = multiprocessing.get_context("fork")
    result = Campaign(target=target.name, count=count, seed=seed)
    t0 = time.perf_counter()
    index = 0
    while index < count:
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_child, args=(child, target, seed_input, work, seed, index, count, memory_mb))
        proc.start()
        child.close()
        index = _watch(parent, proc, result, index, time_limit_s)
        parent.close()
        proc.join(5)
        if proc.is_alive():
            proc.kill()
            proc.join(5)
    result.seconds = time.perf_counter() - t0
    return result


def _record(result: Campaign, index: int, outcome: str, detail: str) -> None:
    result.outcomes[outcome] += 1
    if outcome.split(":")[0] in FAILURES and outcome not in result.examples:
        result.examples[outcome] = f"case {index}: {detail}"


def _watch(conn: Any, proc: Any, result: Campaign, index: int, time_limit_s: float) -> int:
    """Follow one child; the next case index to start from (after a hang or a death, the one after)."""
    current: int | None = None
    while True:
        if not conn.poll(time_limit_s if current is not None else 120.0):
            proc.kill()
            if current is None:
                raise RuntimeError(f"the fuzz child of {result.target} did not start")
            _record(result, current, "hang", f"over {time_limit_s} s")
            return current + 1
        try:
            msg = conn.recv()
        except EOFError:
            if current is None:
                return index if proc.exitcode == 0 else index + 1
            _record(result, current, "died", f"exit code {proc.exitcode}")
            return current + 1
        if msg[0] == "start":
            current = msg[1]
        elif msg[0] == "done":
            _, i, outcome, detail, seconds = msg
            if seconds > result.slowest_s:
                result.slowest_s, result.slowest_case = seconds, i
            _record(result, i, outcome, detail)
            current = None
            index = i + 1
        else:
            return result.count
