"""Seeded full-size sample drives mined with the packaged configuration and with one option
changed: the slow tests that pin what a front-end step recovers on a tuning drive."""

from __future__ import annotations

from pathlib import Path


def recall_on_and_off(tmp_path: Path, *, kind: str, seed: int, frames: int, off_toml: str,
                      distance_split: float, base_toml: str = "") -> dict[str, dict[str, tuple[int, int]]]:
    """Track recall (``evaluation.track_recall`` groups) of the drive mined with the packaged
    configuration ("on") and with ``off_toml`` overlaid ("off"); ``base_toml`` is overlaid on both
    (another step held off, so that the test sees its own step alone)."""
    from fleetmine.mining import load_config, mine_recording
    from fleetmine.mining.evaluation import track_recall
    from fleetmine.mining.evaluation_io import load_sequence
    from fleetmine.samples import GroundTruthSink, McapSink, feed, generate

    drive = generate(kind=kind, frames=frames, seed=seed, size="full")
    mcap, gt = tmp_path / "drive.mcap", tmp_path / "gt"
    feed(drive, [McapSink(drive, mcap), GroundTruthSink(drive, gt)])
    on, off = tmp_path / "on.toml", tmp_path / "off.toml"
    on.write_text(base_toml)
    off.write_text(base_toml + "\n" + off_toml)
    recall = {}
    for name, config in (("on", on), ("off", off)):
        result = mine_recording(mcap, tmp_path / name, config=load_config(config))
        recall[name] = track_recall(load_sequence(result.sidecar, gt), distance_split=distance_split)
    return recall
