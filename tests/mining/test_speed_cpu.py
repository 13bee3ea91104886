"""The CPU rewrites of issue 12's second speed pass give what the code they replaced gave (the whole
pipeline's sidecar and Parquet tables were compared byte for byte on the KITTI-like seed-1 drive;
these tests pin the pieces against the replaced code, kept here as references, on seeded inputs)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fleetmine.mining.backend.association import close_binary
from fleetmine.mining.backend.selection import multi_branch_search
from fleetmine.mining.frontend.observations import mask_from_pixels, sample_quantiles, trim_stray_rows, window_medians
from fleetmine.mining.types import Mask


# -- references: the replaced code --------------------------------------------------------------------
def _closing_reference(crop: np.ndarray, kx: int, ky: int) -> np.ndarray:
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * kx + 1, 2 * ky + 1))
    return cv2.morphologyEx(crop, cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)


def _medians_reference(values: np.ndarray, radius: int) -> np.ndarray:
    padded = np.pad(values, ((0, 0), (radius, radius)), mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * radius + 1, axis=1)
    return np.partition(windows, radius, axis=2)[..., radius]


def _tight_reference(crop: np.ndarray, x0: int, y0: int, image_size: tuple[int, int]) -> Mask:
    rows, cols = np.flatnonzero(crop.any(axis=1)), np.flatnonzero(crop.any(axis=0))
    part = crop[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1].astype(bool)
    return Mask(x0=x0 + int(cols[0]), y0=y0 + int(rows[0]), crop=part, image_size=image_size)


def _mask_reference(pixels: np.ndarray, image_size: tuple[int, int], close: int, trim: int) -> Mask:
    h, w = image_size
    ys, xs = np.divmod(pixels, w)
    y0, x0 = int(ys.min()), int(xs.min())
    crop = np.zeros((int(ys.max()) - y0 + 1, int(xs.max()) - x0 + 1), np.uint8)
    crop[ys - y0, xs - x0] = 1
    if close > 0 or trim > 0:
        pad = max(close, trim)
        crop = cv2.copyMakeBorder(crop, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
        if close > 0:
            crop = cv2.morphologyEx(crop, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_RECT, (2 * close + 1,) * 2))
        trim = min(trim, (crop.shape[1] - 2 * pad) // 6)
        if trim > 0:
            crop = cv2.erode(crop, np.ones((1, 2 * trim + 1), np.uint8))
        crop = crop[pad:-pad, pad:-pad]
        if not crop.any():
            crop[ys - y0, xs - x0] = 1
        else:
            return _tight_reference(crop, x0, y0, (h, w))
    return Mask(x0=x0, y0=y0, crop=crop.astype(bool), image_size=(h, w))


def _trim_reference(mask: Mask, radius: int, max_px: int | None) -> Mask:
    crop = mask.crop
    rows = np.flatnonzero(crop.any(axis=1))
    if len(rows) <= 2 * radius:
        return mask
    lefts = crop[rows].argmax(axis=1)
    rights = crop.shape[1] - 1 - crop[rows, ::-1].argmax(axis=1)
    smooth = _medians_reference(np.stack([lefts, rights]), radius)
    a, b = int(smooth[0].min()), int(smooth[1].max())
    if max_px is not None:
        a, b = min(a, max_px), max(b, crop.shape[1] - 1 - max_px)
    if a <= 0 and b >= crop.shape[1] - 1:
        return mask
    part = crop[:, a:b + 1]
    if not part.any():
        return mask
    return _tight_reference(part.astype(np.uint8), mask.x0 + a, mask.y0, mask.image_size)


def _search_reference(q: np.ndarray, branching: tuple[int, ...]) -> tuple[np.ndarray, float]:
    n = q.shape[0]
    best: list = [np.zeros(n, bool), 0.0]
    seen: set[frozenset[int]] = set()

    def expand(chosen: list[int], gains: np.ndarray, value: float, depth: int) -> None:
        if value > best[1] + 1e-12:
            best[0], best[1] = np.isin(np.arange(n), chosen), value
        width = branching[depth] if depth < len(branching) else 1
        masked = gains.copy()
        masked[chosen] = -np.inf
        for j in np.argsort(-masked, kind="stable")[:width]:
            if masked[j] <= 0:
                break
            key = frozenset([*chosen, int(j)])
            if key in seen:
                continue
            seen.add(key)
            expand([*chosen, int(j)], gains + 2.0 * q[:, j], value + float(gains[j]), depth + 1)

    expand([], np.diag(q).copy(), 0.0, 0)
    return best[0], best[1]


def _same_mask(a: Mask, b: Mask) -> bool:
    return (a.x0, a.y0, a.image_size, a.crop.dtype) == (b.x0, b.y0, b.image_size, b.crop.dtype) and np.array_equal(a.crop, b.crop)


# -- tests ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("kx", "ky"), [(0, 3), (4, 4), (15, 4), (16, 4), (40, 4), (118, 4), (20, 30), (130, 130)])
def test_close_binary_equals_opencv_closing(kx: int, ky: int) -> None:
    """Small kernels (OpenCV's morphology) and large ones (running box sums, 16-bit and, from
    255 x 255 on, 32-bit sums) close sparse points like ``morphologyEx`` with a zero border."""
    rng = np.random.default_rng(kx * 1000 + ky)
    for _ in range(5):
        h, w = int(rng.integers(1, 120)), int(rng.integers(1, 400))
        crop = np.zeros((h + 2 * ky, w + 2 * kx), np.uint8)
        n = int(rng.integers(1, 400))
        crop[rng.integers(ky, ky + h, n), rng.integers(kx, kx + w, n)] = 1
        closed = close_binary(crop, kx, ky)
        assert closed.dtype == np.uint8 and np.array_equal(closed, _closing_reference(crop, kx, ky))
    assert close_binary(crop, kx, ky).any()


def test_window_medians_equal_the_padded_sliding_partition() -> None:
    rng = np.random.default_rng(5)
    for radius in (1, 3, 6):
        for n in (1, 2, 7, 50):
            values = rng.integers(0, 40, (2, n))
            assert np.array_equal(window_medians(values, radius), _medians_reference(values, radius))


def test_masks_from_pixels_and_trimmed_masks_equal_the_replaced_code() -> None:
    """Padded at allocation and boxed with ``cv2.boundingRect`` (mask_from_pixels, _tight), row
    ends from whole-crop argmax (trim_stray_rows): the same masks."""
    rng = np.random.default_rng(9)
    h, w = 375, 1242
    for trial in range(60):
        y, x = int(rng.integers(0, h - 60)), int(rng.integers(0, w - 80))
        rows, cols = rng.integers(y, y + int(rng.integers(1, 60)), 400), rng.integers(x, x + int(rng.integers(1, 80)), 400)
        stray = rng.random(400) < 0.03  # a few pixels far beside the object
        cols = np.where(stray, np.minimum(cols + 25, w - 1), cols)
        pixels = np.unique(rows * w + cols)
        for close, trim in ((0, 0), (2, 1), (2, 0), (0, 2), (3, 3)):
            mask = mask_from_pixels(pixels, (h, w), close=close, trim=trim)
            assert _same_mask(mask, _mask_reference(pixels, (h, w), close, trim))
            for radius, max_px in ((3, 5), (1, None), (2, 0)):
                assert _same_mask(trim_stray_rows(mask, radius, max_px), _trim_reference(mask, radius, max_px))


def test_sample_quantiles_equal_numpy() -> None:
    rng = np.random.default_rng(2)
    for count in (1, 2, 7, 256):
        samples = rng.normal(size=(30, count, 4)) * 20.0
        samples[3, 0, 1] = np.nan  # a row with a NaN gives NaN, as np.quantile does
        for quantiles in ((0.02, 0.5, 0.98), (0.0, 1.0), (0.3,)):
            got = sample_quantiles(samples, quantiles)
            reference = np.quantile(samples, list(quantiles), axis=1)
            assert got.shape == reference.shape and np.array_equal(got, reference, equal_nan=True)
            assert np.isnan(got[:, 3, 1]).all()


def test_multi_branch_search_equals_the_replaced_search() -> None:
    rng = np.random.default_rng(4)
    for trial in range(60):
        n = int(rng.integers(1, 40))
        a = rng.normal(size=(n, n))
        q = -np.abs(a + a.T) * (rng.random((n, n)) < 0.3)
        q = np.minimum(q, q.T)
        np.fill_diagonal(q, np.round(rng.normal(0.3, 0.5, n), 1 if trial % 2 else 6))  # ties on odd trials
        for branching in ((50, 50, 5, 2, 1, 1), (3, 1), (1,)):
            m, e = multi_branch_search(q, branching)
            m_ref, e_ref = _search_reference(q, branching)
            assert m.dtype == m_ref.dtype and np.array_equal(m, m_ref) and e == e_ref
    m, e = multi_branch_search(np.zeros((0, 0)), (1,))
    assert m.shape == (0,) and e == 0.0


def test_crop_classifier_input_table_gives_the_same_posteriors() -> None:
    """The crops go through one ``cv2.LUT`` (``normalised_input``); the network sees the tensor that
    torch's convert, scale, subtract and divide gave, so the posteriors are equal bit for bit."""
    import torch

    from fleetmine.mining.frontend.classify import CropCNNClassifier, normalised_input

    classifier = CropCNNClassifier()
    rng = np.random.default_rng(6)
    crops = rng.integers(0, 256, (40, 64, 64, 3), dtype=np.uint8)
    crops[0] = np.arange(256, dtype=np.uint8).repeat(48)[:64 * 64 * 3].reshape(64, 64, 3)  # every value
    x = torch.from_numpy(crops).permute(0, 3, 1, 2).float().div_(255.0)
    reference = (x - classifier.mean) / classifier.std
    got = normalised_input(crops, classifier.input_table)
    assert torch.equal(got, reference) and got.stride() == reference.stride()
    with torch.inference_mode():
        expected = torch.softmax(classifier.inference(reference), dim=1).numpy().astype(np.float64)
    assert np.array_equal(classifier.predict_crops(crops), expected)


def _ransac_reference(points: np.ndarray, config, rng: np.random.Generator):
    from fleetmine.mining.frontend.ground import UP, _refit
    from fleetmine.mining.types import GroundPlane

    n = len(points)
    triples = rng.integers(0, n, size=(config.iterations, 3))
    a, b, c = points[triples[:, 0]], points[triples[:, 1]], points[triples[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-9
    normals = normals[ok] / norms[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, a[ok])
    upright = np.abs(normals @ UP) >= np.cos(np.radians(config.max_tilt_deg))
    normals, offsets = normals[upright], offsets[upright]
    score_pts = points[rng.integers(0, n, size=min(n, 3000))]
    counts = (np.abs(score_pts @ normals.T + offsets) < config.inlier_threshold_m).sum(axis=0)
    best = int(np.argmax(counts))
    inliers = points[np.abs(points @ normals[best] + offsets[best]) < config.inlier_threshold_m]
    normal, offset = _refit(inliers)
    return GroundPlane(normal=normal, offset=offset)


def test_ransac_counts_in_place_give_the_same_plane() -> None:
    from fleetmine.mining.frontend.ground import GroundConfig, fit_plane_ransac

    rng = np.random.default_rng(8)
    ground = np.c_[rng.uniform(-8, 8, 6000), 1.65 + rng.normal(0, 0.04, 6000), rng.uniform(3, 40, 6000)]
    clutter = np.c_[rng.uniform(-8, 8, 3000), rng.uniform(-1, 1.6, 3000), rng.uniform(3, 40, 3000)]
    points = np.concatenate([ground, clutter])
    config = GroundConfig()
    got = fit_plane_ransac(points, config, np.random.default_rng(1))
    reference = _ransac_reference(points, config, np.random.default_rng(1))
    assert got is not None and np.array_equal(got.normal, reference.normal) and got.offset == reference.offset
