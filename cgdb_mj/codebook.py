"""The SIFT codebook (paper §II-C): sparse affinity propagation on a k-nearest-neighbour graph, or k-means.

The paper's recipe: SIFT features of the 6 bounding-box-face views of every model (choosing those
views is the caller's job; this module takes the feature matrix), each feature's 500 nearest
neighbours as a sparse similarity graph (similarity = negative squared Euclidean distance),
affinity propagation (Frey & Dueck 2007) on that graph, and each word the *mean* of its cluster
(not the exemplar). Affinity propagation does not take a number of clusters: the preference (the
self-similarity, one scalar here) sets it, and `build_codebook_ap` searches the preference until
the number of words is within a tolerance (5%) of the target (1500).

scikit-learn's AffinityPropagation keeps three dense n × n matrices; `affinity_propagation` passes
the same messages only on the graph's edges plus self-loops, vectorised over edges (edges sorted by
row and processed in cache-sized blocks of rows; row maxima by `np.maximum.reduceat`, column
sums as a sparse vector-matrix product). Its memory is about 4 float32 and 2 int32 values per
edge (plus the input graph): 10⁵ features × 501 edges ≈ 1.2 GB, about 2 GB at the peak. The kNN
graph (`knn_graph`) is exact brute force: O(n² · 128) flops, minutes for 10⁵ features.

Descriptor space: words live in RootSIFT space by default (``descriptor="rootsift"``: each SIFT
descriptor L1-normalised, then square-rooted, so Euclidean distance between words is the Hellinger
distance between gradient histograms; Arandjelović & Zisserman 2012). On the PSB train split this
raised CapSet_π's nearest-neighbour precision from 0.58 to 0.61 with the same 1500 words
(``benchmarks/results``); ``descriptor="sift"`` clusters raw SIFT as the paper did. Features are
stored raw; the codebook applies its transform when it is built and when it quantises.

Quantisation: a descriptor's word is its nearest word (Euclidean, in the codebook's descriptor
space); a view's bag of words is binary (presence/absence, [26] in the paper).
"""

from __future__ import annotations

import logging
import math
import operator
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from scipy.sparse import csr_array

from cgdb_mj.errors import CgdbInputError

log = logging.getLogger(__name__)

DESCRIPTOR_DIM = 128
"""Length of a SIFT descriptor."""

# Rows of descriptors per block when computing distances to the words: a block's (rows, n_words)
# float64 distance matrix stays near 16 MB for 1500 words.
_QUANTIZE_BLOCK = 1024

DESCRIPTOR_SPACES = ("rootsift", "sift")
"""Descriptor spaces a codebook can cluster and quantise in (see the module docstring)."""
# Bump when a codebook builder changes what it returns for the same features and arguments.
_CODEBOOK_VERSION = 1


def root_sift(descriptors: np.ndarray) -> np.ndarray:
    """(n, 128) float32 RootSIFT of (n, 128) non-negative SIFT descriptors: sqrt(d / sum(d)); an
    all-zero descriptor stays zero. Unit L2 norm rows."""
    x = np.asarray(descriptors, dtype=np.float32)
    if (x < 0).any():
        raise CgdbInputError("RootSIFT needs SIFT descriptors >= 0: these have negative entries")
    total = x.sum(axis=1, keepdims=True)
    return np.sqrt(np.divide(x, total, out=np.zeros_like(x), where=total > 0))


def to_descriptor_space(descriptors: np.ndarray, descriptor: str) -> np.ndarray:
    """Raw SIFT descriptors (n, 128) in the codebook space ``descriptor`` (one of DESCRIPTOR_SPACES)."""
    if descriptor == "rootsift":
        return root_sift(descriptors)
    if descriptor == "sift":
        return np.asarray(descriptors)
    raise CgdbInputError(f"descriptor={descriptor!r}: use one of {DESCRIPTOR_SPACES}")


@dataclass(frozen=True, eq=False)
class Codebook:
    """Visual words for quantising SIFT descriptors.

    words: (k, 128) float32, read-only, in the space ``descriptor`` ("rootsift" or "sift"; raw
    SIFT descriptors given to `quantize` and `bags` are taken there first). method:
    "affinity_propagation" or "kmeans". params: the resolved build parameters and outcomes
    (JSON-serialisable values; `dict(codebook.params)`).
    """

    words: np.ndarray
    method: str
    params: Mapping[str, object] = field(default_factory=dict)
    descriptor: str = "rootsift"

    def __post_init__(self) -> None:
        words = np.array(self.words, dtype=np.float32, copy=True)
        if words.ndim != 2 or words.shape[0] < 1 or words.shape[1] != DESCRIPTOR_DIM:
            raise CgdbInputError(
                f"codebook words have shape {words.shape}: give a (k, {DESCRIPTOR_DIM}) array with k >= 1"
            )
        if not np.isfinite(words).all():
            raise CgdbInputError("codebook words contain NaN or inf: rebuild the codebook from finite features")
        if self.descriptor not in DESCRIPTOR_SPACES:
            raise CgdbInputError(f"codebook descriptor={self.descriptor!r}: use one of {DESCRIPTOR_SPACES}")
        words.setflags(write=False)
        object.__setattr__(self, "words", words)
        object.__setattr__(self, "params", MappingProxyType(dict(self.params)))

    @property
    def n_words(self) -> int:
        """Number of words k."""
        return self.words.shape[0]

    def quantize(self, descriptors: np.ndarray) -> np.ndarray:
        """(n,) int32 index of the nearest word (Euclidean in the codebook's space; ties to the lower
        index) of each of (n, 128) raw SIFT descriptors."""
        x = _check_features(descriptors, "descriptors", allow_empty=True)
        return nearest_rows(to_descriptor_space(x, self.descriptor), self.words)

    def save(self, path: str | os.PathLike) -> None:
        """Write the codebook to ``path`` (.npz: words, method, descriptor, params as JSON)."""
        np.savez(path, **self._arrays())

    @classmethod
    def load(cls, path: str | os.PathLike) -> Codebook:
        """A codebook written by `save`; an .npz with only ``words`` (k, 128) is taken as raw-SIFT words."""
        if not os.path.isfile(path):
            raise CgdbInputError(f"codebook file {path} does not exist")
        with np.load(path) as z:
            if "words" not in z.files:
                raise CgdbInputError(f"{path} holds no 'words' array: not a codebook")
            return cls._from_arrays({key: z[key] for key in z.files})

    def _arrays(self) -> dict[str, np.ndarray]:
        import json

        return {"words": self.words, "method": np.array(self.method), "descriptor": np.array(self.descriptor),
                "params": np.array(json.dumps(dict(self.params), default=str))}

    @classmethod
    def _from_arrays(cls, arrays: dict[str, np.ndarray]) -> Codebook:
        import json

        meta = {key: str(arrays[key]) for key in ("method", "params", "descriptor") if key in arrays}
        return cls(arrays["words"], meta.get("method", "given"), json.loads(meta.get("params", "{}")),
                   meta.get("descriptor", "sift"))

    def bags(self, descriptors: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """(n_views, k) bool binary bags of words: word j is present in view v.

        descriptors: (n, 128) of all views stacked; offsets: (n_views + 1,) int, view v owns rows
        offsets[v]:offsets[v + 1] (CSR; offsets[0] = 0, offsets[-1] = n). A view without
        features has an empty bag.
        """
        x = _check_features(descriptors, "descriptors", allow_empty=True)
        offsets = np.asarray(offsets)
        if offsets.ndim != 1 or offsets.size < 1 or not np.issubdtype(offsets.dtype, np.integer):
            raise CgdbInputError(
                f"offsets must be a 1-D integer array of n_views + 1 row offsets, got {offsets.dtype} {offsets.shape}"
            )
        # Signed, so that falling offsets show as negative counts rather than wrapping round.
        offsets = offsets.astype(np.int64)
        counts = np.diff(offsets)
        if offsets[0] != 0 or offsets[-1] != len(x) or (counts < 0).any():
            raise CgdbInputError(
                f"offsets must rise from 0 to the number of descriptors ({len(x)}); got {offsets[0]} … {offsets[-1]}"
                " with steps of at least 0"
            )
        bags = np.zeros((len(counts), self.n_words), dtype=bool)
        bags[np.repeat(np.arange(len(counts)), counts), self.quantize(x)] = True
        return bags


@dataclass(frozen=True)
class APResult:
    """Affinity propagation's clusters.

    exemplars: (K,) int64 sorted point indices. labels: (n,) int64 cluster of each point (an index
    into exemplars), -1 for a point with no graph edge to any exemplar. n_iter: iterations run.
    converged: the exemplar set stayed the same for `convergence_iter` iterations.
    """

    exemplars: np.ndarray
    labels: np.ndarray
    n_iter: int
    converged: bool


def _check_features(x: np.ndarray, what: str, *, allow_empty: bool = False) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim != 2 or x.shape[1] != DESCRIPTOR_DIM:
        raise CgdbInputError(f"{what} have shape {x.shape}: give an (n, {DESCRIPTOR_DIM}) array of SIFT descriptors")
    if not allow_empty and len(x) == 0:
        raise CgdbInputError(f"no {what}: give at least one SIFT descriptor")
    if not np.issubdtype(x.dtype, np.number) or not np.isfinite(x).all():
        raise CgdbInputError(f"{what} must be finite numbers")
    return x


def nearest_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(n,) int32 index of the row of y (m, d) nearest to each row of x (n, d), Euclidean, ties to the lower index.

    Brute force in float64 by blocks of rows (|x|² − 2 x·y + |y|², exact enough to order
    integer-valued SIFT distances), memory O(block · m).
    """
    y64 = np.asarray(y, dtype=np.float64)
    y_sq = np.einsum("ij,ij->i", y64, y64)
    out = np.empty(len(x), dtype=np.int32)
    for start in range(0, len(x), _QUANTIZE_BLOCK):
        block = np.asarray(x[start : start + _QUANTIZE_BLOCK], dtype=np.float64)
        # |x|² is the same for every word of a row, so it does not change the argmin.
        d = y_sq - 2.0 * (block @ y64.T)
        out[start : start + len(block)] = np.argmin(d, axis=1)
    return out


def knn_graph(features: np.ndarray, n_neighbors: int = 500) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each feature's n_neighbors nearest other features as a CSR similarity graph.

    features: (n, d). Returns indptr (n + 1,) int64, indices (n · k,) int32 (row i lists its
    neighbours, nearest first, never i itself), similarities (n · k,) float32 = −squared
    Euclidean distance; k = min(n_neighbors, n − 1). Exact (scikit-learn brute force): time
    O(n² d), memory O(n k) for the result plus scikit-learn's blocked distance computation.
    """
    from sklearn.neighbors import NearestNeighbors

    x = np.asarray(features, dtype=np.float32)
    if x.ndim != 2 or len(x) < 2:
        raise CgdbInputError(f"features have shape {x.shape}: give an (n, d) array with n >= 2")
    k = min(operator.index(n_neighbors), len(x) - 1)
    if k < 1:
        raise CgdbInputError(f"n_neighbors={n_neighbors}: give at least 1")
    nn = NearestNeighbors(n_neighbors=k, algorithm="brute").fit(x)
    dist, ind = nn.kneighbors()  # without X: a point is not its own neighbour
    indptr = np.arange(0, len(x) * k + 1, k, dtype=np.int64)
    similarities = np.square(dist.astype(np.float32, copy=False)).ravel()
    np.negative(similarities, out=similarities)
    return indptr, ind.astype(np.int32).ravel(), similarities


def _with_self_loops(indptr, indices, similarities, preference):
    """Edge arrays with a self-loop (similarity = preference) appended to every row."""
    n = len(indptr) - 1
    m = len(indices) + n
    # int32 indices where they fit: half the memory, and scipy keeps them without a copy.
    index = np.int32 if m < 2**31 else np.int64
    lengths = np.diff(indptr)
    new_indptr = (indptr + np.arange(n + 1)).astype(index)
    diag = new_indptr[1:] - 1
    is_diag = np.zeros(m, dtype=bool)
    is_diag[diag] = True
    rows = np.repeat(np.arange(n, dtype=np.int32), lengths + 1)
    cols = np.empty(m, dtype=index)
    cols[~is_diag] = indices
    cols[diag] = np.arange(n)
    s = np.empty(m, dtype=similarities.dtype)
    s[~is_diag] = similarities
    s[diag] = preference
    return new_indptr, rows, cols, s, diag, is_diag


# Edges per block of rows: the block's message slices and temporaries (about 8 arrays) stay in a
# core's L2 cache, where a whole-array pass over 10⁷ edges would stream from memory each time.
_BLOCK_EDGES = 1 << 15


class _Messages:
    """Responsibilities r and availabilities a on the edges of a CSR graph whose rows end with their self-loop."""

    def __init__(self, ptr: np.ndarray, cols: np.ndarray, s: np.ndarray, damping: float, seed: int) -> None:
        n = len(ptr) - 1
        # As in Frey's reference code (and scikit-learn) a seeded tiny noise breaks ties; the
        # self-loops' draws are kept so that set_preference applies the same ones to another preference.
        finfo = np.finfo(s.dtype)
        z = np.random.default_rng(seed).standard_normal(len(s), dtype=s.dtype)
        s += (finfo.eps * s + finfo.tiny * 100) * z
        self._eps, self._tiny = finfo.eps, finfo.tiny
        self._z_diag = z[ptr[1:] - 1]
        self.s = s
        self.r = np.zeros_like(s)
        self.a = np.zeros_like(s)
        # Column sums as a sparse vector-matrix product on a matrix whose data array holds the
        # positive responsibilities: scipy's compiled loop is 3-5 times faster than np.bincount.
        self.positive = csr_array((np.zeros_like(s), cols, ptr), shape=(n, n))
        self.ptr = self.positive.indptr
        self.cols = self.positive.indices
        self.ones = np.ones(n, dtype=s.dtype)
        self.diag = ptr[1:] - 1
        self.keep, self.step = s.dtype.type(damping), s.dtype.type(1.0 - damping)
        first_rows = np.searchsorted(ptr, np.arange(0, ptr[-1], _BLOCK_EDGES), side="right") - 1
        self.blocks = np.unique(np.r_[first_rows, n])
        widest = int(np.max(ptr[self.blocks[1:]] - ptr[self.blocks[:-1]]))
        self._v = np.empty(widest, dtype=s.dtype)
        self._new = np.empty(widest, dtype=s.dtype)

    def set_preference(self, preference: np.ndarray) -> None:
        """Give the self-loops the self-similarity preference (n,), with the same tie-breaking noise."""
        p = np.asarray(preference, dtype=self.s.dtype)
        self.s[self.diag] = p + (self._eps * p + self._tiny * 100) * self._z_diag

    def run(self, max_iter: int, convergence_iter: int, count_window: float | None = None) -> tuple[np.ndarray, int, bool]:
        """Iterate until the exemplar set has been the same for convergence_iter consecutive
        iterations (converged), or, with count_window, until the number of exemplars has stayed
        within count_window (a fraction of it) for as long (stopped, not converged); at most
        max_iter iterations. Returns (exemplars (n,) bool, iterations, converged)."""
        exemplar = self.exemplars()
        streak = 0
        counts: list[int] = []
        for it in range(max_iter):
            self.update()
            now = self.exemplars()
            streak = streak + 1 if np.array_equal(now, exemplar) else 1
            exemplar = now
            counts.append(int(now.sum()))
            if it < convergence_iter or not exemplar.any():  # scikit-learn's rule
                continue
            if streak >= convergence_iter:
                return exemplar, it + 1, True
            recent = counts[-convergence_iter:]
            if count_window is not None and max(recent) - min(recent) <= count_window * recent[-1]:
                return exemplar, it + 1, False
        return exemplar, max_iter, False

    def update(self) -> None:
        """One damped iteration: all responsibilities, then all availabilities."""
        spans = list(zip(self.blocks[:-1].tolist(), self.blocks[1:].tolist()))
        for r0, r1 in spans:
            self._responsibilities(r0, r1)
        col = self.ones @ self.positive
        for r0, r1 in spans:
            self._availabilities(r0, r1, col)

    def exemplars(self) -> np.ndarray:
        """(n,) bool: a(k,k) + r(k,k) > 0."""
        return (self.a[self.diag] + self.r[self.diag]) > 0

    def _responsibilities(self, r0: int, r1: int) -> None:
        e0, e1 = int(self.ptr[r0]), int(self.ptr[r1])
        s, a, r = self.s[e0:e1], self.a[e0:e1], self.r[e0:e1]
        v, new = self._v[: e1 - e0], self._new[: e1 - e0]
        starts = self.ptr[r0:r1] - e0
        # Each edge loses its row's best competing a + s: the row's maximum, or the second best at
        # the argmax (when the maximum is shared, the second best equals it).
        np.add(a, s, out=v)
        best = np.maximum.reduceat(v, starts)
        best_e = np.repeat(best, np.diff(self.ptr[r0 : r1 + 1]))
        at_best = np.flatnonzero(v == best_e)
        row = np.searchsorted(starts, at_best, side="right") - 1
        unique = np.bincount(row, minlength=r1 - r0)[row] == 1
        v[at_best] = -np.inf
        second = np.maximum.reduceat(v, starts)
        np.subtract(s, best_e, out=new)
        only = at_best[unique]
        new[only] = s[only] - second[row[unique]]
        r *= self.keep
        new *= self.step
        r += new
        positive = self.positive.data[e0:e1]
        np.maximum(r, 0, out=positive)
        d = self.diag[r0:r1] - e0
        positive[d] = r[d]  # r(k,k) enters a(i,k) whatever its sign

    def _availabilities(self, r0: int, r1: int, col: np.ndarray) -> None:
        e0, e1 = int(self.ptr[r0]), int(self.ptr[r1])
        a, positive, new = self.a[e0:e1], self.positive.data[e0:e1], self._new[: e1 - e0]
        # mode="clip" spares take its bounds checks: the columns are valid by construction.
        np.take(col, self.cols[e0:e1], out=new, mode="clip")
        new -= positive
        d = self.diag[r0:r1] - e0
        self_a = new[d]
        np.minimum(new, 0, out=new)
        new[d] = self_a
        a *= self.keep
        new *= self.step
        a += new


def affinity_propagation(
    indptr: np.ndarray,
    indices: np.ndarray,
    similarities: np.ndarray,
    preference: float | np.ndarray,
    *,
    damping: float = 0.5,
    max_iter: int = 200,
    convergence_iter: int = 15,
    seed: int = 0,
) -> APResult:
    """Affinity propagation on a sparse similarity graph (Frey & Dueck 2007), messages on edges only.

    indptr (n + 1,), indices (n_edges,), similarities (n_edges,): CSR rows, row i holding the
    similarities s(i, k) to its neighbours k (no self edges; every row at least one edge; the
    graph need not be symmetric). preference: scalar or (n,) self-similarity s(k, k). Messages are
    computed in the similarities' float dtype (float32 or float64).

    Updates, with damping λ: r(i,k) ← λ r + (1−λ)[s(i,k) − max_{k'≠k}(a(i,k') + s(i,k'))];
    a(i,k) ← λ a + (1−λ) min(0, r(k,k) + Σ_{i'∉{i,k}} max(0, r(i',k))) for i ≠ k, and
    a(k,k) ← λ a + (1−λ) Σ_{i'≠k} max(0, r(i',k)). Exemplars: a(k,k) + r(k,k) > 0; converged once
    that set is unchanged for convergence_iter iterations. As in Frey's reference code (and
    scikit-learn) a seeded tiny noise breaks ties, and the exemplars are refined once: each
    cluster's exemplar becomes the member with the largest summed similarity from the other
    members, a missing edge counting as the row's smallest similarity (for a kNN graph, an upper
    bound on the missing one). On a complete graph this reproduces scikit-learn's dense result.
    """
    indptr = np.asarray(indptr, dtype=np.int64)
    indices = np.asarray(indices)
    s_in = np.asarray(similarities)
    dtype = s_in.dtype if s_in.dtype in (np.float32, np.float64) else np.dtype(np.float64)
    n = len(indptr) - 1
    valid = n >= 1 and indptr[0] == 0 and indptr[-1] == len(indices) == len(s_in)
    if not valid or (np.diff(indptr) < 0).any():
        raise CgdbInputError("the graph is not valid CSR: indptr must rise from 0 to len(indices) = len(similarities)")
    if (np.diff(indptr) < 1).any():
        raise CgdbInputError("a point has no neighbour in the graph: give every row at least one edge")
    if len(indices) and (indices.min() < 0 or indices.max() >= n):
        raise CgdbInputError(f"graph indices must lie in [0, {n}): they name the neighbouring points")
    rows_in = np.repeat(np.arange(n, dtype=np.int32 if n < 2**31 else np.int64), np.diff(indptr))
    if (indices == rows_in).any():
        raise CgdbInputError("the graph has self edges: leave them out, the preference is the self-similarity")
    _check_damping(damping)
    pref = np.broadcast_to(np.asarray(preference, dtype=dtype), (n,))
    if not (np.isfinite(s_in).all() and np.isfinite(pref).all()):
        raise CgdbInputError("similarities and preference must be finite")

    ptr, rows, cols, s, _, is_diag = _with_self_loops(indptr, indices, s_in.astype(dtype), pref)
    messages = _Messages(ptr, cols, s, damping, seed)
    exemplar, n_iter, converged = messages.run(max_iter, convergence_iter)
    if not converged:
        log.warning("affinity propagation did not converge in %d iterations (%d exemplars)", n_iter, exemplar.sum())
    return _clusters(messages, rows, is_diag, exemplar, n_iter, converged)


def _check_damping(damping: float) -> None:
    if not 0.5 <= damping < 1.0:
        raise CgdbInputError(f"damping={damping}: give a value in [0.5, 1)")


def _clusters(
    messages: _Messages, rows: np.ndarray, is_diag: np.ndarray, exemplar: np.ndarray, n_iter: int, converged: bool
) -> APResult:
    """APResult of an exemplar set: each point's most similar exemplar, exemplars refined once."""
    ptr, cols, s = messages.ptr, messages.cols, messages.s
    n = len(ptr) - 1
    centres = np.flatnonzero(exemplar)
    if centres.size == 0:
        return APResult(np.zeros(0, np.int64), np.full(n, -1, np.int64), n_iter, converged)
    labels = _assign(rows, cols, s, is_diag, ptr[:-1], centres, n)
    centres = _refine(rows, cols, s, is_diag, ptr[:-1], labels, centres, n)
    labels = _assign(rows, cols, s, is_diag, ptr[:-1], centres, n)
    order = np.argsort(centres)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    labels = np.where(labels >= 0, rank[np.maximum(labels, 0)], -1)
    return APResult(centres[order].astype(np.int64), labels.astype(np.int64), n_iter, converged)


def _assign(rows, cols, s, is_diag, starts, centres, n):
    """(n,) index into centres of each point's most similar centre among its edges (itself for a centre), or -1."""
    slot = np.full(n, -1, dtype=np.int64)
    slot[centres] = np.arange(len(centres))
    to_centre = np.where((slot[cols] >= 0) & ~is_diag, s, -np.inf)
    best = np.maximum.reduceat(to_centre, starts)
    hit = np.flatnonzero((to_centre == np.repeat(best, np.diff(np.r_[starts, len(s)]))) & (to_centre > -np.inf))
    # Ties to the lower centre slot, as a dense argmax over the centres would break them.
    hit = hit[np.lexsort((slot[cols[hit]], rows[hit]))]
    first = np.ones(len(hit), dtype=bool)
    first[1:] = rows[hit[1:]] != rows[hit[:-1]]
    labels = np.full(n, -1, dtype=np.int64)
    labels[rows[hit[first]]] = slot[cols[hit[first]]]
    labels[centres] = np.arange(len(centres))
    return labels


def _refine(rows, cols, s, is_diag, starts, labels, centres, n):
    """(K,) the member of each cluster with the largest summed similarity from its other members."""
    off = ~is_diag
    floor = np.minimum.reduceat(np.where(off, s, np.inf), starts)
    member = labels >= 0
    floor_sum = np.bincount(labels[member], weights=floor[member], minlength=len(centres))
    inside = off & (labels[rows] >= 0) & (labels[rows] == labels[cols])
    excess = np.bincount(cols[inside], weights=(s[inside] - floor[rows[inside]]), minlength=n)
    idx = np.flatnonzero(member)
    score = floor_sum[labels[idx]] - floor[idx] + excess[idx]
    # Best score per cluster, ties to the lower point index.
    order = np.lexsort((idx, -score, labels[idx]))
    first = np.ones(len(order), dtype=bool)
    first[1:] = labels[idx[order[1:]]] != labels[idx[order[:-1]]]
    best = np.empty(len(centres), dtype=np.int64)
    best[labels[idx[order[first]]]] = idx[order[first]]
    return best


def cluster_means(features: np.ndarray, labels: np.ndarray, n_clusters: int) -> np.ndarray:
    """(n_clusters, d) float32 mean of the features (n, d) of each label in [0, n_clusters); none may be empty."""
    counts = np.bincount(labels, minlength=n_clusters)
    if len(counts) != n_clusters or (counts == 0).any():
        raise CgdbInputError("every cluster needs at least one member and labels must lie in [0, n_clusters)")
    order = np.argsort(labels, kind="stable")
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    sums = np.add.reduceat(np.asarray(features, dtype=np.float64)[order], starts, axis=0)
    return (sums / counts[:, None]).astype(np.float32)


def build_codebook_ap(
    features: np.ndarray,
    n_words: int = 1500,
    *,
    n_neighbors: int = 500,
    tolerance: float = 0.05,
    damping: float = 0.9,
    max_iter: int = 300,
    convergence_iter: int = 15,
    max_searches: int = 16,
    seed: int = 0,
    descriptor: str = "rootsift",
) -> Codebook:
    """The paper's codebook: affinity propagation on the features' kNN graph, words = cluster means.

    features: (n, 128) raw SIFT descriptors, clustered in the space ``descriptor``. The preference
    is p = q · median(edge similarities) (negative), and q is searched (bracketing by factors of
    4, then regula falsi on the cluster count against log q) until a run to convergence (or to
    max_iter) ends within `tolerance` of n_words. After `max_searches` steps (at most two more
    runs follow) the q whose count came closest is run to convergence from the messages at hand
    and kept, with a warning if its count is out of tolerance.

    The search is one continuation: each step starts from the messages the previous one left. A
    step stops once the number of exemplars has stayed within a tenth of `tolerance` for
    `convergence_iter` iterations, since only that number steers the search; a step that lands
    within `tolerance` goes on to convergence (the same exemplar set for `convergence_iter`
    iterations), and the search resumes if the count drifted out on the way. The result is
    therefore that of the whole search (params["search"] and the seed reproduce it), not of a
    cold `affinity_propagation` run at the preference found. Damping 0.9: at 0.7 a few dozen
    exemplars of a 10⁵-feature graph keep flipping periodically. Points the graph leaves without
    an exemplar join the nearest exemplar. params records the preference, the cluster count, the
    last run's iterations and whether it converged, and the search's history ([q, clusters,
    iterations] per step).
    """
    x = to_descriptor_space(_check_features(features, "features"), descriptor)
    target = operator.index(n_words)
    if not 1 <= target <= len(x):
        raise CgdbInputError(f"n_words={n_words}: give between 1 and the number of features ({len(x)})")
    if not 0 < tolerance < 1:
        raise CgdbInputError(f"tolerance={tolerance}: give a fraction in (0, 1), e.g. 0.05")
    _check_damping(damping)
    graph = knn_graph(x, n_neighbors)
    median = float(np.median(graph[2]))
    scale = median if median < 0 else -1.0  # all-duplicate features: any negative scale will do
    n_neighbours = int(graph[0][1] - graph[0][0])
    ptr, rows, cols, s, _, is_diag = _with_self_loops(*graph, scale)
    del graph
    messages = _Messages(ptr, cols, s, damping, seed)
    (exemplar, n_iter, converged), history = _search_preference(messages, len(x), scale, target, tolerance, max_iter,
                                                                convergence_iter, max_searches)
    q_best = history[-1][0]
    if not converged:
        log.warning("affinity propagation did not converge in %d iterations (%d exemplars)", n_iter, exemplar.sum())
    res = _clusters(messages, rows, is_diag, exemplar, n_iter, converged)
    k_best = len(res.exemplars)
    if abs(k_best - target) > tolerance * target:
        log.warning(
            "codebook: %d clusters after %d searches, target %d ± %.0f%%", k_best, len(history), target, 100 * tolerance
        )
    if k_best == 0:
        raise CgdbInputError(
            "affinity propagation found no exemplar: raise max_iter or damping, or use build_codebook_kmeans"
        )
    labels = res.labels.copy()
    missing = labels < 0
    if missing.any():
        labels[missing] = nearest_rows(x[missing], x[res.exemplars])
    words = cluster_means(x, labels, len(res.exemplars))
    params = {
        "n_words_target": target,
        "n_words": len(res.exemplars),
        "n_features": len(x),
        "n_neighbors": n_neighbours,
        "tolerance": tolerance,
        "preference": q_best * scale,
        "preference_over_median": q_best,
        "damping": damping,
        "max_iter": max_iter,
        "convergence_iter": convergence_iter,
        "n_iter": res.n_iter,
        "converged": res.converged,
        "search": [list(h) for h in history],
        "seed": seed,
    }
    return Codebook(words, "affinity_propagation", params, descriptor)


def _search_preference(messages: _Messages, n: int, scale: float, target: int, tolerance: float, max_iter: int,
                       convergence_iter: int, max_searches: int) -> tuple[tuple[np.ndarray, int, bool], list]:
    """The preference search of `build_codebook_ap`, one continuation of ``messages``: q (the
    preference over the median similarity ``scale``) bracketed by factors of 4, then regula falsi
    on the cluster count against log q, until a run lands within ``tolerance`` of ``target``
    and stays there to convergence, or ``max_searches`` steps have run (then the q that came
    closest is run to convergence). (the last run's (exemplar mask, iterations, converged), the
    history [(q, clusters, iterations)] of every run, the kept one last)."""
    history: list[tuple[float, int, int]] = []
    state: tuple[np.ndarray, int, bool] | None = None

    def count(q: float, exact: bool) -> int:
        nonlocal state
        messages.set_preference(np.full(n, q * scale))
        state = messages.run(max_iter, convergence_iter, None if exact else tolerance / 10)
        history.append((q, int(state[0].sum()), state[1]))
        log.info("preference %.4g × median similarity: %d clusters (%d iterations%s)",
                 q, history[-1][1], state[1], ", to convergence" if exact else "")
        return history[-1][1]

    def close(k: int) -> bool:
        return abs(k - target) <= tolerance * target

    # A more negative preference (larger q) gives fewer clusters. `many` is the largest q seen
    # with too many clusters, `few` the smallest with too few.
    q = 1.0
    many: tuple[float, int] | None = None
    few: tuple[float, int] | None = None
    while True:
        k = count(q, exact=False)
        exact_last = False
        if close(k):
            k = count(q, exact=True)  # the count can drift on the way to convergence
            exact_last = True
            if close(k):
                break
        if len(history) >= max_searches:
            q_closest = min(history, key=lambda h: (abs(h[1] - target), h[0]))[0]
            if not (q_closest == q and exact_last):
                count(q_closest, exact=True)
            break
        if k > target:
            many = (q, k) if many is None or q > many[0] else many
        else:
            few = (q, k) if few is None or q < few[0] else few
        if few is None:
            q = many[0] * 4.0
        elif many is None:
            q = few[0] / 4.0
        else:
            # Regula falsi on K against log q, kept off the bracket's ends.
            frac = (many[1] - target) / (many[1] - few[1])
            t_many, t_few = math.log(many[0]), math.log(few[0])
            q = math.exp(t_many + min(max(frac, 0.1), 0.9) * (t_few - t_many))
    return state, history


def build_codebook_kmeans(
    features: np.ndarray,
    n_words: int = 1500,
    *,
    seed: int = 0,
    batch_size: int = 4096,
    n_init: int = 3,
    max_iter: int = 100,
    descriptor: str = "rootsift",
) -> Codebook:
    """The fast alternative: scikit-learn's MiniBatchKMeans (seeded) on (n, 128) raw SIFT features
    taken to the space ``descriptor``; words = its centres."""
    from sklearn.cluster import MiniBatchKMeans

    x = to_descriptor_space(_check_features(features, "features"), descriptor)
    k = operator.index(n_words)
    if not 1 <= k <= len(x):
        raise CgdbInputError(f"n_words={n_words}: give between 1 and the number of features ({len(x)})")
    km = MiniBatchKMeans(
        n_clusters=k, random_state=seed, batch_size=batch_size, n_init=n_init, max_iter=max_iter
    ).fit(np.asarray(x, dtype=np.float32))
    params = {"n_words": k, "n_features": len(x), "batch_size": batch_size, "n_init": n_init,
              "max_iter": max_iter, "inertia": float(km.inertia_), "seed": seed}
    return Codebook(km.cluster_centers_, "kmeans", params, descriptor)


def build_codebook(
    features: np.ndarray,
    n_words: int = 1500,
    *,
    method: str = "affinity_propagation",
    seed: int = 0,
    descriptor: str = "rootsift",
    use_cache: bool = True,
) -> Codebook:
    """About n_words words from (n, 128) raw SIFT features; method "affinity_propagation" (the
    paper's) or "kmeans"; ``descriptor`` the space they are clustered in ("rootsift" or "sift").

    Both are deterministic for a seed, and minutes long on a store's features: the codebook is
    cached on disk (``cgdb_mj.cache``) keyed by the features' content and every argument, so a
    killed benchmark or build resumes past it (``use_cache=False`` builds it anew)."""
    builders = {"affinity_propagation": build_codebook_ap, "kmeans": build_codebook_kmeans}
    if method not in builders:
        raise CgdbInputError(f"method={method!r}: use 'affinity_propagation' or 'kmeans'")
    if not use_cache:
        return builders[method](features, n_words, seed=seed, descriptor=descriptor)
    import sklearn

    from cgdb_mj import cache

    x = _check_features(features, "features")
    key = cache.content_key(x, n_words, method, seed, descriptor, sklearn.__version__, _CODEBOOK_VERSION)
    hit = cache.load_arrays("codebook", key)
    if hit is not None:
        return Codebook._from_arrays(hit)
    codebook = builders[method](x, n_words, seed=seed, descriptor=descriptor)
    cache.store_arrays("codebook", key, codebook._arrays())
    return codebook
