"""Sparse affinity propagation against scikit-learn's dense one, the codebook builders, quantisation and bags."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist
from sklearn.cluster import AffinityPropagation

from cgdb_mj.codebook import (
    Codebook,
    affinity_propagation,
    build_codebook,
    build_codebook_ap,
    build_codebook_kmeans,
    cluster_means,
    knn_graph,
    nearest_rows,
    root_sift,
)
from cgdb_mj.errors import CgdbInputError


def blobs(rng: np.random.Generator, n_centres: int, per_centre: int, dim: int, spread: float, noise: float):
    """(n, dim) float32 points around n_centres random centres, and the (n_centres, dim) centres."""
    centres = rng.uniform(0.0, spread, size=(n_centres, dim))
    x = np.repeat(centres, per_centre, axis=0) + rng.normal(0.0, noise, size=(n_centres * per_centre, dim))
    return x.astype(np.float32), centres


def complete_graph(s: np.ndarray):
    """CSR arrays of every off-diagonal entry of a dense (n, n) similarity matrix."""
    n = len(s)
    off = ~np.eye(n, dtype=bool)
    return np.arange(0, n * (n - 1) + 1, n - 1), np.nonzero(off)[1], s[off]


@pytest.mark.parametrize(
    ("preference", "damping"), [("median", 0.5), ("min", 0.5), ("half_median", 0.8), ("triple_median", 0.7)]
)
def test_sparse_ap_on_a_complete_graph_reproduces_sklearn(preference, damping):
    rng = np.random.default_rng(1)
    x, _ = blobs(rng, 7, 25, 6, 20.0, 3.0)
    x = x.astype(np.float64)
    s = -cdist(x, x, "sqeuclidean")
    median = np.median(s)
    p = {"median": median, "min": s.min(), "half_median": 0.5 * median, "triple_median": 3 * median}[preference]
    dense = AffinityPropagation(affinity="precomputed", preference=p, damping=damping, random_state=0, max_iter=400)
    dense.fit(s)
    sparse = affinity_propagation(*complete_graph(s), p, damping=damping, max_iter=400)
    assert len(sparse.exemplars) > 1
    np.testing.assert_array_equal(sparse.exemplars, dense.cluster_centers_indices_)
    np.testing.assert_array_equal(sparse.labels, dense.labels_)
    assert sparse.n_iter == dense.n_iter_


def test_sparse_ap_on_a_knn_graph_recovers_separated_blobs():
    rng = np.random.default_rng(2)
    x, _ = blobs(rng, 12, 20, 128, 100.0, 2.0)
    graph = knn_graph(x, 40)
    # A preference between the within-blob and the between-blob similarities.
    within = -2 * 128 * 2.0**2
    result = affinity_propagation(*graph, 30 * within, damping=0.7)
    assert result.converged
    truth = np.repeat(np.arange(12), 20)
    assert len(result.exemplars) == 12
    # One cluster per blob: the labels are a relabelling of the truth.
    assert len(set(zip(truth.tolist(), result.labels.tolist()))) == 12


def test_knn_graph_lists_the_nearest_other_points():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(60, 128)).astype(np.float32)
    indptr, indices, sims = knn_graph(x, 5)
    d = cdist(x, x, "sqeuclidean")
    np.fill_diagonal(d, np.inf)
    expected = np.argsort(d, axis=1)[:, :5]
    np.testing.assert_array_equal(indices.reshape(60, 5), expected)
    np.testing.assert_allclose(-sims.reshape(60, 5), np.take_along_axis(d, expected, 1), rtol=1e-4)
    np.testing.assert_array_equal(indptr, np.arange(0, 301, 5))


def test_ap_rejects_bad_graphs():
    s = np.array([-1.0, -2.0])
    with pytest.raises(CgdbInputError, match="self edges"):
        affinity_propagation(np.array([0, 1, 2]), np.array([0, 0]), s, -1.0)
    with pytest.raises(CgdbInputError, match="no neighbour"):
        affinity_propagation(np.array([0, 2, 2]), np.array([1, 1]), s, -1.0)
    with pytest.raises(CgdbInputError, match="damping"):
        affinity_propagation(np.array([0, 1, 2]), np.array([1, 0]), s, -1.0, damping=0.2)


def test_preference_search_reaches_the_target_within_tolerance():
    rng = np.random.default_rng(4)
    x, _ = blobs(rng, 300, 5, 128, 60.0, 12.0)
    target = 120
    cb = build_codebook_ap(x, target, n_neighbors=100, seed=0, descriptor="sift")
    assert cb.method == "affinity_propagation"
    assert abs(cb.n_words - target) <= 0.05 * target
    assert cb.params["n_words"] == cb.n_words
    assert len(cb.params["search"]) >= 2  # the first guess did not land: the search did the work
    assert cb.words.dtype == np.float32 and not cb.words.flags.writeable


def test_ap_words_are_the_means_of_their_clusters_not_exemplars():
    rng = np.random.default_rng(5)
    x, centres = blobs(rng, 20, 15, 128, 100.0, 3.0)
    cb = build_codebook_ap(x, 20, n_neighbors=50, descriptor="sift")
    assert cb.n_words == 20
    p = cb.params
    # The codebook comes from a warm-started search; on separated blobs every run finds the same
    # clusters, so a cold run at the preference found reproduces them.
    result = affinity_propagation(
        *knn_graph(x, 50), p["preference"], damping=p["damping"], max_iter=p["max_iter"], seed=p["seed"]
    )
    labels = np.where(result.labels >= 0, result.labels, nearest_rows(x, x[result.exemplars]))
    np.testing.assert_allclose(cb.words, cluster_means(x, labels, len(result.exemplars)), rtol=1e-6)
    np.testing.assert_allclose(cb.words, [x[labels == j].mean(axis=0) for j in range(cb.n_words)], rtol=1e-5)
    # A mean is not one of the features, and on separated blobs it sits near its blob's centre
    # (σ √(128 / 15) ≈ 9 away, where a feature is σ √128 ≈ 34 away).
    assert cdist(cb.words, x).min() > 1.0
    assert cdist(cb.words, centres).min(axis=1).max() < 12.0


def test_kmeans_codebook_is_seeded_and_finds_the_centres():
    rng = np.random.default_rng(6)
    x, centres = blobs(rng, 16, 30, 128, 100.0, 3.0)
    a = build_codebook_kmeans(x, 16, seed=3, descriptor="sift")
    b = build_codebook(x, 16, method="kmeans", seed=3, descriptor="sift")
    assert a.method == "kmeans" and a.n_words == 16
    np.testing.assert_array_equal(a.words, b.words)
    assert cdist(a.words, centres).min(axis=1).max() < 12.0
    with pytest.raises(CgdbInputError, match="method"):
        build_codebook(x, 16, method="som")


def test_codebooks_are_cached_by_the_features_content_and_every_argument(monkeypatch, tmp_path):
    from cgdb_mj import codebook

    monkeypatch.setenv("CGDB_MJ_CACHE", str(tmp_path))  # an empty cache: the first build of each is a build
    builds = []
    for name in ("build_codebook_kmeans", "build_codebook_ap"):
        real = getattr(codebook, name)
        monkeypatch.setattr(codebook, name, lambda *a, _real=real, **kw: builds.append(1) or _real(*a, **kw))
    rng = np.random.default_rng(12)
    x, _ = blobs(rng, 8, 30, 128, 100.0, 3.0)
    x = np.abs(x)  # SIFT-like: non-negative
    built = build_codebook(x, 8, method="kmeans", seed=1)
    again = build_codebook(x, 8, method="kmeans", seed=1)
    assert len(builds) == 1  # read, not built again
    np.testing.assert_array_equal(again.words, built.words)
    assert (again.method, again.descriptor, dict(again.params)) == (built.method, built.descriptor, dict(built.params))
    fresh = build_codebook(x, 8, method="kmeans", seed=1, use_cache=False)
    np.testing.assert_array_equal(fresh.words, built.words)
    assert len(builds) == 2
    variants = [(x, 8, "kmeans", 2, "rootsift"), (x[:-1], 8, "kmeans", 1, "rootsift"), (x, 9, "kmeans", 1, "rootsift"),
                (x, 8, "kmeans", 1, "sift"), (x, 8, "affinity_propagation", 1, "rootsift")]
    for features, words, method, seed, descriptor in variants + variants:
        build_codebook(features, words, method=method, seed=seed, descriptor=descriptor)
    assert len(builds) == 2 + len(variants)  # each built once, then read


def test_quantize_returns_the_nearest_word():
    rng = np.random.default_rng(7)
    cb = Codebook(rng.uniform(0, 100, size=(300, 128)), "kmeans", descriptor="sift")
    x = rng.uniform(0, 100, size=(2500, 128)).astype(np.float32)  # more rows than one block
    ids = cb.quantize(x)
    assert ids.dtype == np.int32
    np.testing.assert_array_equal(ids, cdist(x, cb.words).argmin(axis=1))
    np.testing.assert_array_equal(cb.quantize(cb.words[[5, 299, 0]]), [5, 299, 0])


def test_bags_mark_the_words_present_in_each_view():
    rng = np.random.default_rng(8)
    cb = Codebook(rng.uniform(0, 100, size=(50, 128)), "kmeans")
    counts = np.array([4, 0, 7, 1])
    offsets = np.r_[0, np.cumsum(counts)]
    x = rng.uniform(0, 100, size=(offsets[-1], 128))
    bags = cb.bags(x, offsets)
    ids = cb.quantize(x)
    assert bags.shape == (4, 50) and bags.dtype == bool
    for v in range(4):
        np.testing.assert_array_equal(np.flatnonzero(bags[v]), np.unique(ids[offsets[v] : offsets[v + 1]]))
    assert not bags[1].any()
    with pytest.raises(CgdbInputError, match="offsets"):
        cb.bags(x, np.array([0, 3, 2, offsets[-1]]))
    with pytest.raises(CgdbInputError, match="offsets"):
        cb.bags(x, offsets[:-1])


def test_rootsift_codebooks_quantise_raw_sift_by_hellinger_distance():
    rng = np.random.default_rng(9)
    raw = rng.integers(0, 256, size=(3000, 128)).astype(np.float32)
    raw[:, :64] *= rng.uniform(0, 1, size=(3000, 1))  # histograms of different shapes and masses
    r = root_sift(raw)
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(root_sift(5.0 * raw), r, rtol=1e-5)  # the descriptor's mass does not matter
    assert not root_sift(np.zeros((1, 128))).any()
    cb = build_codebook(raw, 40, method="kmeans", seed=0)
    assert cb.descriptor == "rootsift"
    # The word of a raw descriptor is the one nearest in Hellinger distance between the L1-normalised histograms.
    p = raw / raw.sum(axis=1, keepdims=True)
    hellinger = cdist(np.sqrt(p), cb.words)
    np.testing.assert_array_equal(cb.quantize(raw), hellinger.argmin(axis=1))
    with pytest.raises(CgdbInputError, match="descriptor"):
        Codebook(cb.words, "kmeans", descriptor="surf")
    with pytest.raises(CgdbInputError, match="negative"):
        cb.quantize(-raw[:3])


def test_a_saved_codebook_loads_back_the_same(tmp_path):
    rng = np.random.default_rng(10)
    cb = build_codebook_kmeans(rng.integers(0, 256, size=(400, 128)).astype(np.float32), 12, seed=1)
    cb.save(tmp_path / "cb.npz")
    back = Codebook.load(tmp_path / "cb.npz")
    np.testing.assert_array_equal(back.words, cb.words)
    assert (back.method, back.descriptor, dict(back.params)) == (cb.method, cb.descriptor, dict(cb.params))
    np.savez(tmp_path / "words.npz", words=cb.words)  # words alone: raw SIFT, as before descriptor spaces
    assert Codebook.load(tmp_path / "words.npz").descriptor == "sift"
    with pytest.raises(CgdbInputError, match="does not exist"):
        Codebook.load(tmp_path / "missing.npz")


def test_codebook_rejects_bad_words_and_descriptors():
    with pytest.raises(CgdbInputError, match="shape"):
        Codebook(np.zeros((10, 64)), "kmeans")
    cb = Codebook(np.zeros((3, 128)), "kmeans", {"seed": 1})
    assert dict(cb.params) == {"seed": 1}
    with pytest.raises(CgdbInputError, match="shape"):
        cb.quantize(np.zeros((5, 127)))
    with pytest.raises(CgdbInputError, match="n_words"):
        build_codebook_kmeans(np.zeros((5, 128)), 6)
    # Falling offsets are refused in any integer type (unsigned ones would wrap round in np.diff).
    for dtype in (np.int64, np.uint32, np.uint64):
        with pytest.raises(CgdbInputError, match="must rise"):
            cb.bags(np.zeros((3, 128)), np.array([0, 2, 1, 3], dtype=dtype))


def test_ap_codebook_is_deterministic_for_a_seed():
    rng = np.random.default_rng(8)
    x, _ = blobs(rng, 200, 4, 128, 60.0, 12.0)
    a = build_codebook_ap(x, 60, n_neighbors=80, seed=2, descriptor="sift")
    b = build_codebook_ap(x, 60, n_neighbors=80, seed=2, descriptor="sift")
    np.testing.assert_array_equal(a.words, b.words)
    assert a.params == b.params
    assert all(steps >= 1 for _, _, steps in a.params["search"])


def test_cluster_means_divide_each_cluster_by_its_own_size():
    rng = np.random.default_rng(13)
    x = rng.normal(size=(10, 128))
    labels = np.array([2, 0, 0, 1, 0, 2, 0, 0, 1, 0])  # clusters of 6, 2 and 2 features
    means = cluster_means(x, labels, 3)
    assert means.dtype == np.float32
    np.testing.assert_allclose(means, [x[labels == j].mean(axis=0) for j in range(3)], rtol=1e-5, atol=1e-6)
    with pytest.raises(CgdbInputError, match="at least one member"):
        cluster_means(x, labels, 4)


def test_ap_labels_name_each_points_exemplar():
    # Blobs listed in a shuffled order, so that refining an exemplar can change the order of the
    # clusters: a point's label is still the index of its own cluster's exemplar.
    for seed in range(10):
        rng = np.random.default_rng(seed)
        x, _ = blobs(rng, 12, 20, 16, 100.0, 2.0)
        perm = rng.permutation(len(x))
        x, truth = x[perm], np.repeat(np.arange(12), 20)[perm]
        result = affinity_propagation(*knn_graph(x, 40), -3000.0, damping=0.7)
        assert len(result.exemplars) == 12 and (np.diff(result.exemplars) > 0).all()
        np.testing.assert_array_equal(result.labels[result.exemplars], np.arange(12))
        np.testing.assert_array_equal(truth[result.exemplars[result.labels]], truth)


def test_ap_points_left_without_an_exemplar_join_the_nearest_one():
    # A sparse kNN graph (15 of a blob's 19 others) leaves a few points with no edge to any
    # exemplar; each joins its nearest exemplar, so every word is still the mean of one whole blob.
    rng = np.random.default_rng(5)
    x, centres = blobs(rng, 12, 20, 128, 100.0, 3.0)
    cb = build_codebook_ap(x, 12, n_neighbors=15, descriptor="sift")
    assert cb.n_words == 12
    blob = cdist(cb.words, centres).argmin(axis=1)
    assert sorted(blob) == list(range(12))
    truth = np.repeat(np.arange(12), 20)
    np.testing.assert_allclose(cb.words, cluster_means(x, truth, 12)[blob], rtol=1e-5)


def test_codebooks_are_rootsift_unless_asked():
    rng = np.random.default_rng(14)
    raw = rng.integers(0, 256, size=(300, 128)).astype(np.float32)
    built = build_codebook_kmeans(raw, 10, seed=0)
    assert built.descriptor == "rootsift"
    np.testing.assert_allclose(built.words, build_codebook_kmeans(root_sift(raw), 10, seed=0, descriptor="sift").words,
                               rtol=1e-5, atol=1e-6)
    given = Codebook(built.words, "kmeans")
    assert given.descriptor == "rootsift"
    np.testing.assert_array_equal(given.quantize(raw), cdist(root_sift(raw), given.words).argmin(axis=1))
