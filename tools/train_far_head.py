"""Train the mining far-range proposal head on the synthetic world (fleetmine.mining.train_far_head).

    .venv/bin/python tools/train_far_head.py --out fleetmine/mining/weights/far_head.pt --work /tmp/far_head_drives

Renders the training drives (seeds 200-223, KITTI-like and RobotCar, a quarter of them on the
real-calibrated street) and the held-out ones (250-251) under ``--work`` once, then trains. Mining
takes its training drives from the outside; this script hands in the synthetic world's renderer.
"""

from __future__ import annotations

from pathlib import Path

from fleetmine.mining.train_far_head import cli
from fleetmine.samples import GroundTruthSink, McapSink, feed, generate


def render(kind: str, seed: int, frames: int, world: str, root: Path) -> Path:
    """The folder of one labelled drive (drive.mcap + gt/), rendered once."""
    name = f"{kind}_full_{frames}f_s{seed}" + ("" if world == "default" else f"_{world}")
    folder = Path(root) / name
    if (folder / ".rendered").is_file():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    drive = generate(kind=kind, frames=frames, seed=seed, size="full", world=world)
    feed(drive, [McapSink(drive, folder / "drive.mcap"), GroundTruthSink(drive, folder / "gt")])
    (folder / ".rendered").touch()
    return folder


if __name__ == "__main__":
    raise SystemExit(cli(render=render))
