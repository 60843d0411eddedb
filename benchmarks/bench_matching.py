"""Codebook build time and Cap matching time on synthetic data (``cgdb_mj.codebook``, ``cgdb_mj.descriptors``).

Codebook: synthetic SIFT-like features (128-d, non-negative, norm about 512 as OpenCV's, drawn
around 3 × n_words random centres), built the paper's way (exact 500-nearest-neighbour graph,
sparse affinity propagation, preference search to n_words ± 5%) and with MiniBatchKMeans;
the kNN graph, the search and each affinity-propagation run are timed apart. Quantisation time of
the features against the words is reported too.

Matching: one Cap against synthetic stores of n models × 60 caps × 1500-word bags (24 uint64
words, each bit set with probability 1/8, about a Cap_π's density), with the cap sizes
precomputed as a store keeps them; the best and median of repeated scans, the bytes of the store
scanned per second, and a plain streaming read of the store (numpy sum) for comparison. Then
the same through a ``CapIndex`` (what ``neighbours.nearest_models`` uses): its build time, and
its matching time for the store's own cap (about 190 words), for a sensed-like Cap of
``--sensed-words`` random words (a scan of 3 views holds about 75) and for dense Caps of half and
of nine tenths of the words, against the scan's, and its memory.
Everything runs on one core (numpy's elementwise loops are single-threaded; BLAS and
scikit-learn are held to one thread here). Run:

    python benchmarks/bench_matching.py [--features 10000 30000] [--words 1500] [--models 10000 100000]
                                        [--prior 0] [--repeats 20] [--sensed-words 75] [--skip-ap] [--out DIR]

``--prior P`` matches with the Jaccard prior (``descriptors.match(..., prior=P)``, float64 ratios)
instead of eq. (3).

With ``--out DIR`` the figures go to ``DIR/bench_matching.json``.
"""

from __future__ import annotations

import os

# One core, as the figures are meant: set before numpy and scikit-learn load their thread pools.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import logging  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from cgdb_mj.codebook import build_codebook_ap, build_codebook_kmeans, knn_graph  # noqa: E402
from cgdb_mj.descriptors import CapIndex, cardinality, match, n_packed_words, pack_bags  # noqa: E402
from cgdb_mj.provenance import write_result  # noqa: E402


def synthetic_features(n: int, n_centres: int, seed: int = 0) -> np.ndarray:
    """(n, 128) float32 SIFT-like features: non-negative, norm about 512, around n_centres random centres."""
    rng = np.random.default_rng(seed)
    centres = rng.gamma(0.5, 1.0, size=(n_centres, 128))
    centres *= 512.0 / np.linalg.norm(centres, axis=1, keepdims=True)
    x = centres[rng.integers(0, n_centres, n)] + rng.normal(0.0, 20.0, size=(n, 128))
    return np.clip(x, 0.0, 255.0).astype(np.float32)


def bench_codebook(n_features: int, n_words: int, *, ap: bool = True, seed: int = 0) -> dict:
    """Seconds to build the codebooks (AP with its preference search, k-means) on synthetic features."""
    x = synthetic_features(n_features, 3 * n_words, seed)
    row: dict = {"n_features": n_features, "n_words_target": n_words}
    if ap:
        t = time.perf_counter()
        graph = knn_graph(x, 500)
        row["knn_graph_s"] = time.perf_counter() - t
        row["graph_edges"] = int(len(graph[1]))
        t = time.perf_counter()
        cb = build_codebook_ap(x, n_words, seed=seed)
        row["ap_total_s"] = time.perf_counter() - t  # includes its own kNN graph
        row["ap_words"] = cb.n_words
        row["ap_runs"] = len(cb.params["search"])
        row["ap_search"] = cb.params["search"]
        row["ap_n_iter_final"] = cb.params["n_iter"]
        row["ap_converged"] = cb.params["converged"]
    t = time.perf_counter()
    km = build_codebook_kmeans(x, n_words, seed=seed)
    row["kmeans_s"] = time.perf_counter() - t
    t = time.perf_counter()
    km.quantize(x)
    row["quantize_per_1e5_s"] = (time.perf_counter() - t) * 1e5 / n_features
    return row


def synthetic_store(n_models: int, n_words: int = 1500, seed: int = 0) -> np.ndarray:
    """(n_models, 60, w) uint64 random CapSets, each bit set with probability 1/8 (bits beyond n_words clear)."""
    rng = np.random.default_rng(seed)
    w = n_packed_words(n_words)
    store = np.empty((n_models, 60, w), dtype=np.uint64)
    tail = np.uint64((1 << (n_words - 64 * (w - 1))) - 1)
    for first in range(0, n_models, 4096):  # bounded temporaries
        block = store[first : first + 4096]
        block[...] = rng.integers(0, 2**64, size=block.shape, dtype=np.uint64)
        for _ in range(2):
            block &= rng.integers(0, 2**64, size=block.shape, dtype=np.uint64)
        block[..., -1] &= tail
    return store


def _timings(f, repeats: int) -> np.ndarray:
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        out.append(time.perf_counter() - t)
    return np.array(out)


def bench_match(n_models: int, n_words: int = 1500, k: int = 10, repeats: int = 20, seed: int = 0,
                prior: float = 0.0, sensed_words: int = 75) -> dict:
    """Seconds for one Cap against a synthetic store (best, median), bytes scanned per second, a
    plain read's time; a CapIndex's build time and matching times for the same and a sparse Cap."""
    store = synthetic_store(n_models, n_words, seed)
    sizes = cardinality(store)
    query = store[n_models // 2, 7].copy()
    result = match(query, store, k, sizes=sizes, prior=prior)  # warm-up; the scan must find its own cap
    assert result.models[0] == n_models // 2 and result.views[0] == 7
    scan = _timings(lambda: match(query, store, k, sizes=sizes, prior=prior), repeats)
    unsized = _timings(lambda: match(query, store, k, prior=prior), max(3, repeats // 4))
    read = _timings(lambda: store.sum(), repeats)
    t = time.perf_counter()
    index = CapIndex(store, sizes)
    built = time.perf_counter() - t
    sensed = np.zeros(n_words, bool)
    sensed[np.random.default_rng(seed + 1).choice(n_words, sensed_words, replace=False)] = True
    sensed = pack_bags(sensed)
    # Caps of half and of nine tenths of the words: the index counts the latter through the words it lacks.
    dense_words = {"dense": n_words // 2, "full": 9 * n_words // 10}
    dense = {}
    for name, words in dense_words.items():
        bag = np.zeros(n_words, bool)
        bag[np.random.default_rng(seed + 2).choice(n_words, words, replace=False)] = True
        dense[name] = pack_bags(bag)
    for cap in (query, sensed, *dense.values()):  # the index must find what the scan finds
        expected, found = match(cap, store, k, sizes=sizes, prior=prior), index.match(cap, k, prior=prior)
        assert all(np.array_equal(getattr(expected, f), getattr(found, f)) for f in ("models", "distances", "views"))
    indexed = _timings(lambda: index.match(query, k, prior=prior), repeats)
    indexed_sensed = _timings(lambda: index.match(sensed, k, prior=prior), repeats)
    scan_sensed = _timings(lambda: match(sensed, store, k, sizes=sizes, prior=prior), repeats)
    dense_rows = {}
    for name, cap in dense.items():
        dense_rows[f"{name}_words"] = dense_words[name]
        dense_rows[f"index_{name}_best_ms"] = 1e3 * _timings(lambda: index.match(cap, k, prior=prior), max(3, repeats // 4)).min()
        dense_rows[f"scan_{name}_best_ms"] = 1e3 * _timings(
            lambda: match(cap, store, k, sizes=sizes, prior=prior), max(3, repeats // 4)).min()
    return {
        "n_models": n_models,
        "store_bytes": int(store.nbytes),
        "match_best_ms": 1e3 * scan.min(),
        "match_median_ms": 1e3 * float(np.median(scan)),
        "match_gb_per_s": store.nbytes / scan.min() / 1e9,
        "match_without_sizes_best_ms": 1e3 * unsized.min(),
        "read_best_ms": 1e3 * read.min(),
        "read_gb_per_s": store.nbytes / read.min() / 1e9,
        "query_words": int(cardinality(query)),
        "index_build_s": built,
        "index_match_best_ms": 1e3 * indexed.min(),
        "index_match_median_ms": 1e3 * float(np.median(indexed)),
        "sensed_words": sensed_words,
        "index_sensed_best_ms": 1e3 * indexed_sensed.min(),
        "index_sensed_median_ms": 1e3 * float(np.median(indexed_sensed)),
        "scan_sensed_best_ms": 1e3 * scan_sensed.min(),
        **dense_rows,
        "index_bytes": int(index.columns.nbytes),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--features", type=int, nargs="*", default=[10000])
    ap.add_argument("--words", type=int, default=1500)
    ap.add_argument("--models", type=int, nargs="*", default=[10000, 100000])
    ap.add_argument("--prior", type=float, default=0.0, help="Jaccard prior in words (0: eq. (3))")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--sensed-words", type=int, default=75, help="words of the sparse, sensed-like Cap")
    ap.add_argument("--skip-ap", action="store_true", help="k-means only (affinity propagation takes minutes)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)

    report: dict = {"config": vars(args) | {"out": str(args.out)}, "codebook": [], "match": []}
    for n in args.features:
        row = bench_codebook(n, args.words, ap=not args.skip_ap, seed=args.seed)
        report["codebook"].append(row)
        line = f"codebook, {n} features → {args.words} words:"
        if "ap_total_s" in row:
            line += (
                f" kNN graph (500) {row['knn_graph_s']:.1f} s; affinity propagation with preference search"
                f" {row['ap_total_s']:.1f} s ({row['ap_runs']} runs → {row['ap_words']} words, final run"
                f" {row['ap_n_iter_final']} iterations, converged {row['ap_converged']});"
            )
        line += f" k-means {row['kmeans_s']:.1f} s; quantise {row['quantize_per_1e5_s']:.2f} s per 10⁵ features"
        print(line, flush=True)
    for n in args.models:
        row = bench_match(n, args.words, repeats=args.repeats, seed=args.seed, prior=args.prior,
                          sensed_words=args.sensed_words)
        report["match"].append(row)
        print(
            f"match one Cap against {n} models × 60 caps × {args.words} words, prior {args.prior:g}"
            f" ({row['store_bytes'] / 1e6:.0f} MB):"
            f" best {row['match_best_ms']:.1f} ms, median {row['match_median_ms']:.1f} ms,"
            f" {row['match_gb_per_s']:.2f} GB/s scanned;"
            f" without precomputed sizes {row['match_without_sizes_best_ms']:.1f} ms;"
            f" plain read {row['read_best_ms']:.1f} ms ({row['read_gb_per_s']:.1f} GB/s)",
            flush=True,
        )
        print(
            f"  CapIndex: built in {row['index_build_s']:.2f} s; the same Cap ({row['query_words']} words)"
            f" best {row['index_match_best_ms']:.1f} ms, median {row['index_match_median_ms']:.1f} ms;"
            f" a {row['sensed_words']}-word Cap best {row['index_sensed_best_ms']:.1f} ms,"
            f" median {row['index_sensed_median_ms']:.1f} ms (the scan: {row['scan_sensed_best_ms']:.1f} ms);"
            f" a {row['dense_words']}-word Cap {row['index_dense_best_ms']:.1f} ms (the scan:"
            f" {row['scan_dense_best_ms']:.1f} ms); a {row['full_words']}-word Cap {row['index_full_best_ms']:.1f} ms"
            f" (the scan: {row['scan_full_best_ms']:.1f} ms); {row['index_bytes'] / 1e6:.0f} MB",
            flush=True,
        )
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_result(args.out / "bench_matching.json", report, default=float)


if __name__ == "__main__":
    main()
