"""Clustering scale: fast-path HDBSCAN time for N x 128-d embeddings, agreement with exact HDBSCAN
where exact is feasible, and assigning 1,000 new points to an existing clustering.

    .venv/bin/python benchmarks/discovery_scaling.py                      # 10k and 100k
    .venv/bin/python benchmarks/discovery_scaling.py --sizes 10000 100000 1000000
    .venv/bin/python benchmarks/discovery_scaling.py --sizes 10000 100000 --query-sizes 1000000   # + ANN query

Assigning new points: ``approximate_predict`` (HDBSCAN's prediction data) up to ``--assign-max``
and, for every size, the kNN assignment through a faiss IVF index of the clustered points (what
``discover`` stores above 20k tracks); the agreement of the two is printed where both run.
``--query-sizes``: the similarity query (one track, k = 10) through the faiss IVF index against
the exact matrix-vector product of the same normalised points (the baseline, same run), with
recall@10 of the IVF over 200 queries.

The fast and exact rows are HDBSCAN on the 128-d points themselves (excess of mass), as in
research/discovery.md 1.1; ``--umap-sizes`` also times the default discovery path (UMAP to 8-d,
leaf selection). Data: embedding-like seeded blobs (sklearn make_blobs, 128-d, 200 clusters with std U(0.8, 1.6)
in a (-4, 4) box, plus 10 % uniform noise). The numba JIT of the fast path is warmed first (its
first call in a fresh environment compiles for ~100 s; not counted).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "2")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from sklearn.datasets import make_blobs  # noqa: E402
from sklearn.metrics import adjusted_mutual_info_score, adjusted_rand_score  # noqa: E402

from fleetmine.discovery.ann import VectorIndex, assign_knn, core_distances  # noqa: E402
from fleetmine.discovery.clustering import assign_new, cluster_hdbscan, warm_fast_path  # noqa: E402


def data(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k = 200
    x, _ = make_blobs(n_samples=int(n * 0.9), n_features=128, centers=k, center_box=(-4, 4),
                      cluster_std=rng.uniform(0.8, 1.6, k), random_state=seed)
    noise = rng.uniform(x.min(0), x.max(0), (n - len(x), 128))
    return np.vstack([x, noise]).astype(np.float32)[rng.permutation(n)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000])
    p.add_argument("--exact-max", type=int, default=10_000, help="Largest N also clustered exactly.")
    p.add_argument("--new", type=int, default=1000, help="New points assigned to a clustering.")
    p.add_argument("--assign-max", type=int, default=10_000,
                   help="Largest N whose clustering gets the new points (the fast path's prediction data in "
                        "128-d took > 19 min at 100k).")
    p.add_argument("--umap-sizes", type=int, nargs="*", default=[10_000], help="Sizes also run on the default path.")
    p.add_argument("--query-sizes", type=int, nargs="*", default=[], help="Sizes of the similarity-query run.")
    p.add_argument("--no-assign", action="store_true", help="Time the clustering only.")
    args = p.parse_args()
    if args.sizes:
        print(f"warm-up (JIT) {warm_fast_path():.1f} s")
    for n in args.sizes:
        held = data(n + args.new)  # the last --new points arrive later, from the same clusters and noise
        x, new = held[:n], held[n:]
        fast = cluster_hdbscan(x, method="fast-hdbscan", reduce="none", selection="eom")
        line = f"N={n:>8}: fast {fast.seconds:7.1f} s, {fast.n_clusters} clusters, noise {fast.noise / n:.0%}"
        if n <= args.exact_max:
            exact = cluster_hdbscan(x, method="hdbscan", reduce="none", selection="eom")
            ami = adjusted_mutual_info_score(exact.labels, fast.labels)
            line += f"; exact {exact.seconds:.1f} s ({exact.seconds / fast.seconds:.1f}x slower), AMI(fast, exact) {ami:.3f}"
        if n in args.umap_sizes:
            umapped = cluster_hdbscan(x, method="auto", reduce="umap", selection="leaf")
            line += f"; default path (UMAP 8-d + leaf, {umapped.method}) {umapped.seconds:.1f} s"
        print(line, flush=True)
        if not args.no_assign:
            _assign(x, fast, new, predict=n <= args.assign_max)
    for n in args.query_sizes:
        _query(n)


def _assign(x: np.ndarray, fast, new: np.ndarray, *, predict: bool) -> None:  # type: ignore[no-untyped-def]
    n_new = len(new)
    t0 = time.perf_counter()
    index = VectorIndex.build(x, metric="l2", ann_min=0, nprobe=16)  # stored with the clustering
    core = core_distances(index, x)  # likewise
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    knn, _ = assign_knn(index, fast.labels, fast.probabilities, new, core=core)
    t_knn = time.perf_counter() - t0
    exact = VectorIndex.build(x, metric="l2", ann_min=10**12)  # baseline: the same vote, exact neighbours
    t0 = time.perf_counter()
    brute, _ = assign_knn(exact, fast.labels, fast.probabilities, new, core=core)
    t_brute = time.perf_counter() - t0
    line = (f"  assign {n_new} new points to the N={len(x)} clustering: kNN (faiss IVF) {t_knn:.3f} s "
            f"(index + core distances built with the clustering in {t_build:.1f} s; {(knn >= 0).mean():.0%} to a "
            f"cluster); "
            f"exact-kNN baseline {t_brute:.3f} s ({t_brute / t_knn:.1f}x), same label {(brute == knn).mean():.1%}")
    if predict:
        assign_new(fast, new[:10])  # builds the prediction data once (part of the clustering's state)
        t0 = time.perf_counter()
        pred, _ = assign_new(fast, new)
        dt = time.perf_counter() - t0
        line += (f"; approximate_predict {dt:.3f} s ({(pred >= 0).mean():.0%} to a cluster); same label "
                 f"{(pred == knn).mean():.1%}, ARI(kNN, predict) {adjusted_rand_score(pred, knn):.3f}")
    print(line, flush=True)


def _query(n: int, queries: int = 50) -> None:
    x = data(n)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    t0 = time.perf_counter()
    ivf = VectorIndex.build(x, metric="ip", ann_min=0)
    t_build = time.perf_counter() - t0
    q = x[np.random.default_rng(1).choice(n, 200, replace=False)]
    exact_ms, ivf_ms = [], []
    for v in q[:queries]:
        t0 = time.perf_counter()
        sims = x @ v  # the exact index's query (similar.TrackIndex without ANN)
        top = np.argpartition(-sims, 10)[:11]
        top[np.argsort(-sims[top])]
        exact_ms.append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        ivf.search(v, 11)
        ivf_ms.append((time.perf_counter() - t0) * 1e3)
    got, _ = ivf.search(q, 11)
    truth = np.concatenate([np.argpartition(-(q[i:i + 20] @ x.T), 10, axis=1)[:, :11] for i in range(0, len(q), 20)])
    recall = np.mean([len(set(got[i, 1:]) & set(truth[i])) / 10 for i in range(len(q))])  # got[:, 0] is the query
    print(f"similarity query N={n}: IVF (nprobe {ivf.nprobe}, {ivf.faiss_index.nlist} lists, built in {t_build:.0f} s) "
          f"median {np.median(ivf_ms):.2f} ms, exact baseline median {np.median(exact_ms):.1f} ms "
          f"({np.median(exact_ms) / np.median(ivf_ms):.0f}x), recall@10 {recall:.3f}", flush=True)


if __name__ == "__main__":
    main()
