"""Clustering scale: fast-path HDBSCAN time for N x 128-d embeddings, agreement with exact HDBSCAN
where exact is feasible, and assigning 1,000 new points to an existing clustering.

    .venv/bin/python benchmarks/discovery_scaling.py                      # 10k and 100k
    .venv/bin/python benchmarks/discovery_scaling.py --sizes 10000 100000 1000000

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
from sklearn.metrics import adjusted_mutual_info_score  # noqa: E402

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
    args = p.parse_args()
    print(f"warm-up (JIT) {warm_fast_path():.1f} s")
    last = None
    for n in args.sizes:
        x = data(n)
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
        if n <= args.assign_max:
            last = (x, fast)
    if last is not None:
        x, fast = last
        new = data(args.new, seed=99)
        assign_new(fast, new[:10])  # builds the prediction data once (part of the clustering's state)
        t0 = time.perf_counter()
        labels, _ = assign_new(fast, new)
        dt = time.perf_counter() - t0
        print(f"assign {args.new} new points to the N={len(x)} clustering: {dt:.3f} s "
              f"({(labels >= 0).mean():.0%} assigned to a cluster)")


if __name__ == "__main__":
    main()
