"""Train the mining ``crop_cnn`` classifier on the synthetic world (fleetmine.mining.train_classifier).

    .venv/bin/python tools/train_classifier.py --out fleetmine/mining/weights/crop_cnn.pt --seed 1

Mining takes its training drives from the outside; this script hands in the synthetic world.
"""

from __future__ import annotations

from fleetmine.mining.train_classifier import cli
from fleetmine.samples import WORLD

if __name__ == "__main__":
    cli(world=WORLD)
