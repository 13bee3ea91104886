"""The speed rewrites of issue 12 give what the code they replaced gave: index arrays instead of
boolean masks, flat instead of 2D fancy assignment, connectedComponents + bincount instead of
connectedComponentsWithStats (the whole pipeline's outputs were compared byte for byte on three
drives; these tests pin the pieces on seeded random inputs)."""

from __future__ import annotations

import cv2
import numpy as np

from fleetmine.mining.frontend.ground import GroundMap
from fleetmine.mining.frontend.observations import mask_from_pixels
from fleetmine.mining.frontend.proposals import large_components
from fleetmine.mining.types import GroundPlane


def test_large_components_equal_the_stats_based_selection() -> None:
    rng = np.random.default_rng(12)
    support = cv2.GaussianBlur(rng.random((300, 200)).astype(np.float32), (0, 0), 2.0) > 0.52
    n, comp, stats, _ = cv2.connectedComponentsWithStats(support.astype(np.uint8), connectivity=8)
    big = stats[:, cv2.CC_STAT_AREA] >= 10
    big[0] = False
    reference = np.where(big[comp], comp, 0)
    assert n > 10 and 0 < big.sum() < n - 1  # some components are dropped, some kept
    labels = large_components(support, 10)
    assert labels.dtype == reference.dtype and np.array_equal(labels, reference)


def test_mask_from_pixels_sets_the_given_pixels() -> None:
    rng = np.random.default_rng(3)
    h, w = 120, 160
    pixels = rng.choice(h * w, 700, replace=False)
    mask = mask_from_pixels(pixels, (h, w))
    full = np.zeros(h * w, bool)
    full[pixels] = True
    assert np.array_equal(mask.to_full(), full.reshape(h, w))


def test_ground_map_lookup_takes_any_shape() -> None:
    offset = np.arange(12, dtype=np.float32).reshape(3, 4)
    ground = GroundMap(plane=GroundPlane(normal=np.array([0.0, -1.0, 0.0]), offset=1.65), offset=offset,
                       cell_lat=1.0, cell_fwd=2.0, width=4.0)
    lateral = np.array([[-1.5, 0.5], [1.9, 9.0]], np.float32)   # cols 0, 2, 3, outside
    forward = np.array([[0.5, 2.5], [5.9, np.nan]], np.float32)  # rows 0, 1, 2, NaN
    assert np.array_equal(ground.lookup(lateral, forward), np.array([[0.0, 6.0], [11.0, 0.0]], np.float32))
    assert np.array_equal(ground.lookup(lateral.reshape(-1), forward.reshape(-1)), [0.0, 6.0, 11.0, 0.0])
