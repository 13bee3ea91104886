"""The object class taxonomy every stage shares: which classes a detector "knows", which are the
long tail that mining finds as unknown objects, and their KITTI tracking type names.

The synthetic world (``fleetmine.samples``) renders exactly these classes; classifiers, the
tracking evaluation and adaptation use them without depending on the synthetic world.
"""

from __future__ import annotations

__all__ = ["KITTI_TYPES", "KNOWN_CLASSES", "UNKNOWN_CLASSES"]

KNOWN_CLASSES: tuple[str, ...] = ("car", "van", "truck", "bus", "person", "cyclist")
"""Classes a detector or the crop classifier knows (the paper's known categories)."""

UNKNOWN_CLASSES: tuple[str, ...] = ("traffic_cone", "pole", "road_sign", "rubbish_bin", "bench", "potted_tree",
                                    "fire_hydrant", "bollard", "suitcase", "trolley", "screen", "christmas_tree")
"""The long tail: objects of no known class (street and airport scenes)."""

KITTI_TYPES: dict[str, str] = {"car": "Car", "van": "Van", "truck": "Truck", "person": "Pedestrian",
                               "cyclist": "Cyclist", "bus": "Bus"}
"""Known class -> its KITTI tracking label type (other classes are written by their own name)."""
