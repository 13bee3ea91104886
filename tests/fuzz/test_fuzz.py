"""Readers survive bad bytes: seeded byte-level mutations and truncations of every reader's input
give only FleetmineErrors, within a per-input time limit and a memory limit, and leave no partial
output. The default run fuzzes a fast subset; ``-m fuzz`` runs 10,000 inputs per reader."""

from __future__ import annotations

import random
import time
import zlib
from pathlib import Path

import pytest
from fuzz_harness import Target, campaign, mutate
from fuzz_targets import TARGETS

from fleetmine.core.errors import ContractError

FAST = 24  # inputs per reader in the default run
FULL = 10_000


@pytest.fixture(scope="module")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("fuzz-seeds")
    built = {}
    for name, target in TARGETS.items():
        folder = root / name
        folder.mkdir()
        built[name] = target.build(folder)
    return built


def _check(name: str, seeds: dict[str, Path], tmp_path: Path, count: int, seed: int) -> None:
    result = campaign(TARGETS[name], seeds[name], tmp_path / "work", count=count, seed=seed, time_limit_s=20.0)
    print(f"\n{result.line()}")
    assert sum(result.outcomes.values()) == count
    assert result.failures == {}, result.examples
    assert any(k.startswith("error:") for k in result.outcomes), result.outcomes  # the damage was seen


@pytest.mark.timeout(300)
@pytest.mark.parametrize("name", sorted(TARGETS))
def test_fast_subset(name: str, seeds: dict[str, Path], tmp_path: Path) -> None:
    _check(name, seeds, tmp_path, FAST, seed=1)


@pytest.mark.fuzz
@pytest.mark.timeout(7200)
@pytest.mark.parametrize("name", sorted(TARGETS))
def test_full_campaign(name: str, seeds: dict[str, Path], tmp_path: Path) -> None:
    _check(name, seeds, tmp_path, FULL, seed=0)


def test_mutations_are_seeded_and_damage() -> None:
    data = bytes(range(256)) * 8
    a = [mutate(data, random.Random(f"x:{i}")) for i in range(50)]
    b = [mutate(data, random.Random(f"x:{i}")) for i in range(50)]
    assert a == b and all(m != data for m in a) and any(len(m) < len(data) for m in a)


def _bad_build(folder: Path) -> Path:
    (folder / "in.bin").write_bytes(b"0123456789" * 10)
    return folder / "in.bin"


def _bad_run(src: Path, out: Path) -> None:
    """Misbehaves by the CRC of its input: fails cleanly, leaves a partial file, hangs, hogs memory, crashes."""
    kind = zlib.crc32(src.read_bytes()) % 5
    if kind == 0:
        raise ContractError("clean")
    if kind == 1:
        (out / "partial.mcap").write_bytes(b"half")
        raise ContractError("left a file")
    if kind == 2:
        time.sleep(60)
    if kind == 3:
        bytearray(4 << 30)
    raise TypeError("a crash")


def test_the_harness_sees_every_kind_of_failure(tmp_path: Path) -> None:
    target = Target(name="bad", build=_bad_build, run=_bad_run, pick=None)
    seed_input = _bad_build(tmp_path)
    result = campaign(target, seed_input, tmp_path / "work", count=30, seed=0, time_limit_s=1.0, memory_mb=512)
    assert sum(result.outcomes.values()) == 30
    assert set(result.outcomes) == {"error:ContractError", "partial", "hang", "memory", "crash:TypeError"}, result.outcomes
    assert set(result.failures) == {"partial", "hang", "memory", "crash:TypeError"}
    assert "left behind: ['partial.mcap']" in result.examples["partial"]


@pytest.mark.parametrize(("name", "index"), [("mcap", 2311), ("mcap", 3450), ("jpeg", 3160), ("rosbag2", 5240),
                                             ("jpeg", 3526), ("euroc", 165), ("euroc", 1654), ("euroc", 4393)])
def test_crashes_found_by_the_campaign_stay_fixed(name: str, index: int, seeds: dict[str, Path], tmp_path: Path) -> None:
    """Cases of the seed-0 campaign that crashed a reader before its fix (a MemoryError and a
    struct.error from a damaged MCAP summary, cv2's assertion on an empty JPEG, rosbags seeking
    to a damaged chunk offset; a JPEG whose damaged header claims 8224x32536 pixels took 8 s and
    800 MB to decode; EuRoC listings naming a file with a NUL byte or the image folder itself, and
    a sensor.yaml distortion vector OpenCV's stereoRectify refuses)."""
    from fuzz_harness import run_case

    t0 = time.perf_counter()
    outcome, detail = run_case(TARGETS[name], seeds[name], tmp_path, 0, index)
    assert outcome == "ok" or outcome.startswith("error:"), detail  # converted with skips, or refused cleanly
    assert time.perf_counter() - t0 < 5.0


def test_claimed_size_of_png_and_jpeg() -> None:
    import cv2
    import numpy as np

    from fleetmine.core.imagesize import claimed_size

    img = np.zeros((24, 32, 3), np.uint8)
    for ext in (".png", ".jpg"):
        data = cv2.imencode(ext, img)[1].tobytes()
        assert claimed_size(data) == (32, 24)
        assert claimed_size(data[:10]) is None
    assert claimed_size(b"GIF89a") is None
