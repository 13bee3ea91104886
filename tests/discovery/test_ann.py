"""The approximate index (faiss IVF) against exact search, kNN assignment against HDBSCAN's own
``approximate_predict`` and a full re-clustering, and the similarity index kept beside a collection."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from sklearn.datasets import make_blobs
from sklearn.metrics import adjusted_rand_score

from fleetmine.discovery import ann, similar
from fleetmine.discovery.ann import VectorIndex, assign_knn
from fleetmine.discovery.clustering import assign_new, cluster_hdbscan

pytest.importorskip("faiss")


def _blobs(n: int, seed: int = 0, d: int = 32) -> tuple[np.ndarray, np.ndarray]:
    x, y = make_blobs(n_samples=n, n_features=d, centers=12, cluster_std=1.0, center_box=(-8, 8), random_state=seed)
    return x.astype(np.float32), y


def _recall(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.mean([len(set(a[i]) & set(b[i])) / b.shape[1] for i in range(len(a))]))


def test_ivf_index_finds_the_exact_neighbours_and_grows() -> None:
    x, _ = _blobs(6000)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    approx = VectorIndex.build(x, metric="ip", ann_min=1000)
    exact = VectorIndex.build(x, metric="ip", ann_min=10**9)
    assert approx.kind == "ivf" and exact.kind == "exact"
    q = x[:200]
    ia, sa = approx.search(q, 10)
    ie, se = exact.search(q, 10)
    assert (ie[:, 0] == np.arange(200)).all() and np.allclose(se[:, 0], 1.0, atol=1e-5)
    assert _recall(ia, ie) >= 0.9
    assert (np.diff(sa, axis=1) <= 1e-6).all()  # best first
    extra = -x[:5]  # far from everything before: only findable once added
    approx.add(extra)
    idx, _ = approx.search(extra, 1)
    assert len(approx) == 6005 and idx[:, 0].tolist() == list(range(6000, 6005))


def test_l2_exact_search_matches_brute_force_in_chunks() -> None:
    x, _ = _blobs(700, d=8)
    index = VectorIndex.build(x, metric="l2", ann_min=10**9)
    q = x[:300] + 0.01
    idx, d2 = index.search(q, 3)  # 300 queries: two chunks
    brute = ((q[:, None, :] - x[None]) ** 2).sum(-1)
    assert (idx == np.argsort(brute, axis=1)[:, :3]).all()
    assert np.allclose(d2, np.sort(brute, axis=1)[:, :3], rtol=1e-3, atol=1e-3)


def test_knn_assignment_agrees_with_approximate_predict_and_a_full_reclustering() -> None:
    x, _ = _blobs(3000, seed=3)
    old, new = x[:2500], x[2500:]
    state = cluster_hdbscan(old, method="hdbscan", reduce="none", selection="eom")
    pred, _ = assign_new(state, new)
    index = VectorIndex.build(old, metric="l2", ann_min=1000, nprobe=16)
    got, proba = assign_knn(index, state.labels, state.probabilities, new)
    assert (got == pred).mean() >= 0.95 and adjusted_rand_score(pred, got) >= 0.9
    assert ((proba > 0) == (got >= 0)).all() and (proba <= 1).all()
    full = cluster_hdbscan(x, method="hdbscan", reduce="none", selection="eom").labels[2500:]
    assert adjusted_rand_score(full, got) >= 0.9


def test_a_noise_neighbourhood_stays_noise() -> None:
    index = VectorIndex.build(np.array([[0.0, 0], [0.1, 0], [0.2, 0], [5, 5]], np.float32), metric="l2")
    labels, proba = assign_knn(index, np.array([-1, -1, 0, 0]), np.array([0.0, 0, 1, 1]),
                               np.array([[0.05, 0], [5.1, 5]], np.float32), k=3)
    assert labels.tolist() == [-1, 0] and proba[0] == 0 and 0 < proba[1] <= 1


def test_similarity_index_beside_the_collection_uses_and_grows_the_ann_index(
        tiny: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from fleetmine.core.collection import read_table
    from fleetmine.discovery.pipeline import EmbedConfig, embed_collection

    embed_collection(tiny, EmbedConfig(embedder="colour-histogram"))
    monkeypatch.setattr(similar, "ANN_MIN", 10)
    recs = sorted({r for r in read_table(tiny, "tracks")["recording"].to_pylist()})
    aside = tmp_path / "aside"
    shutil.move(tiny / "tracks" / f"recording={recs[1]}", aside)  # the second log arrives later
    first, changed = similar.update_index(tiny)
    assert first.ann is not None and (tiny / similar.ANN_INDEX).is_file() and changed == len(first.track_ids)
    shutil.move(aside, tiny / "tracks" / f"recording={recs[1]}")
    both, changed = similar.update_index(tiny)
    assert changed == len(both.track_ids) - len(first.track_ids) > 0  # appended, old rows kept
    assert both.ann is not None and len(both.ann) == len(both.track_ids)
    assert list(both.recordings[: len(first.recordings)]) == list(first.recordings)
    exact = VectorIndex.build(both.vectors, metric="ip", ann_min=10**9)
    ia, _ = both.query(both.vectors[3], 5)
    ie, _ = exact.search(both.vectors[3], 5)
    assert set(ia.tolist()) == set(ie[0].tolist())  # nlist is small here: every list is probed


def test_streaming_uses_the_stored_knn_index_above_its_threshold(tiny: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from fleetmine.core.collection import read_table
    from fleetmine.discovery import streaming
    from fleetmine.discovery.pipeline import DiscoverConfig, EmbedConfig, discover

    monkeypatch.setattr(streaming, "KNN_MIN", 10)
    calls = []
    monkeypatch.setattr(streaming, "assign_knn", lambda *a, **k: calls.append(1) or assign_knn(*a, **k))
    config = DiscoverConfig(embed=EmbedConfig(embedder="colour-histogram"), min_cluster_size=4, min_samples=4,
                            reduce="none", selection="eom")
    discover(tiny, config)
    assert (tiny / streaming.KNN_STATE).is_file()
    part = min((tiny / "tracks").glob("recording=*/part-0.parquet"))
    table = pq.read_table(part)  # five tracks "arrive new": their cluster columns are empty
    cid = [None if i < 5 else c for i, c in enumerate(table["cluster_id"].to_pylist())]
    pq.write_table(table.set_column(table.column_names.index("cluster_id"), "cluster_id", pa.array(cid, pa.int32())),
                   part)
    again = discover(tiny, config)
    assert again.assigned_only == 5 and calls == [1]
    assert read_table(tiny, "tracks")["cluster_id"].null_count == 0


def test_a_point_sparser_than_its_cluster_is_noise() -> None:
    x, _ = _blobs(1200, seed=5, d=8)
    state = cluster_hdbscan(x, method="hdbscan", reduce="none", selection="eom")
    index = VectorIndex.build(x, metric="l2")
    core = ann.core_distances(index, x)
    inside = x[state.labels >= 0][:20] + 0.01
    far = x[state.labels >= 0][:5] + 40.0  # nearest neighbours in a cluster, but far out
    labels, _ = assign_knn(index, state.labels, state.probabilities, np.vstack([inside, far]), core=core)
    plain, _ = assign_knn(index, state.labels, state.probabilities, far)
    assert (labels[:20] == state.labels[state.labels >= 0][:20]).mean() >= 0.9
    assert (labels[20:] == -1).all() and (plain >= 0).all()
