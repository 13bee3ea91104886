"""The synthetic world: seeded street / airport drives rendered with full ground truth.

``generate(kind=..., frames=..., seed=...)`` returns a ``Drive`` whose frames render lazily;
writers put a drive into the unified MCAP (``write_mcap``), the source formats
(``write_kitti_raw``, ``write_robotcar``, ``write_ros1_bag``) and a ground-truth folder
(``write_ground_truth`` / ``load_ground_truth``). See samples/README.md.
"""

from __future__ import annotations

from fleetmine.samples.domain import DOMAINS, Domain
from fleetmine.samples.drive import EPOCH_NS, Drive, SyntheticFrame, generate
from fleetmine.samples.gt import GTObject
from fleetmine.samples.objects import KNOWN_CLASSES, UNKNOWN_CLASSES
from fleetmine.samples.writers.common import FrameSink, feed
from fleetmine.samples.writers.ground_truth import (
    KITTI_TYPES,
    GroundTruth,
    GroundTruthSink,
    load_ground_truth,
    write_ground_truth,
)
from fleetmine.samples.writers.kitti import KittiRawSink, write_kitti_raw
from fleetmine.samples.writers.mcap import McapSink, write_mcap
from fleetmine.samples.writers.robotcar import RobotCarSink, write_robotcar
from fleetmine.samples.writers.rosbag import RosbagSink, write_ros1_bag
from fleetmine.samples.world import WORLD, SyntheticWorld

__all__ = [
    "DOMAINS", "EPOCH_NS", "KITTI_TYPES", "KNOWN_CLASSES", "UNKNOWN_CLASSES", "Domain", "Drive", "FrameSink",
    "GTObject", "GroundTruth", "GroundTruthSink", "KittiRawSink", "McapSink", "RobotCarSink", "RosbagSink",
    "SyntheticFrame", "SyntheticWorld", "WORLD", "feed", "generate", "load_ground_truth", "write_ground_truth", "write_kitti_raw",
    "write_mcap", "write_robotcar", "write_ros1_bag",
]
