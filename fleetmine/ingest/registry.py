"""The registry of source formats (as rosbags' ``STORAGE_PLUGINS``): name -> ``Source``.

Detection tries the sources in this order; a new format registers itself by adding an entry.
"""

from __future__ import annotations

from fleetmine.ingest.base import Source
from fleetmine.ingest.euroc import EurocSource
from fleetmine.ingest.kitti import KittiSource
from fleetmine.ingest.kitti_object import KittiObjectSource
from fleetmine.ingest.kitti_odometry import KittiOdometrySource
from fleetmine.ingest.kitti_tracking import KittiTrackingSource
from fleetmine.ingest.robotcar import RobotCarSource
from fleetmine.ingest.rosbag import RosbagSource

__all__ = ["SOURCES"]

SOURCES: dict[str, Source] = {
    "kitti": KittiSource(),
    "kitti-tracking": KittiTrackingSource(),
    "kitti-odometry": KittiOdometrySource(),
    "kitti-object": KittiObjectSource(),
    "robotcar": RobotCarSource(),
    "euroc": EurocSource(),
    "rosbag": RosbagSource(),
}
