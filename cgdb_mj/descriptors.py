"""Cap and CapSet descriptors on packed bitsets, the Jaccard distance, and matching (paper §II-B, §II-C, §III-A).

A view's binary bag of words (codebook.Codebook.bags) is packed into ceil(k/64) uint64 words: bit j
of the bag is bit j % 64 of word j // 64. Cap_Ω(v) is the OR of the bags of the views within the
spherical cap of solid angle Ω around the view direction v; a cap of half-angle θ subtends
Ω = 2π(1 − cos θ), so Ω = 0 holds the view alone and Ω = 4π every view. CapSet_Ω of a model is its
Cap_Ω(v) for each of its views v (60 for the truncated-icosahedron viewpoints).

Distances: the Jaccard distance of eq. (3), J(a, b) = (|a ∪ b| − |a ∩ b|) / |a ∪ b|, counted by
popcount; two empty bags are at distance 1 (scipy.spatial.distance.jaccard says 0: sharing no word
is no evidence of likeness, so an empty bag never matches at distance 0). Between a
CapSet and a Cap, eq. (1): D(A, b) = min over a ∈ A of J(a, b). Between two CapSets, eq. (2):
D(A, B) = min over a ∈ A, b ∈ B of J(a, b), the distance of their closest pair of caps, so
D(A, B) = D(B, A) and D(A, A) = 0 unless every cap of A is empty (it is not a metric: the triangle
inequality fails).

A ``prior`` (words, >= 0; 0 gives eq. (3) exactly) adds that many phantom words to every union:
J_p(a, b) = 1 − |a ∩ b| / (|a ∪ b| + p). Eq. (3) rates two bags of 3 words sharing 2 as close as two
bags of 300 sharing 200, so with single views (Ω = 0, about 22 words a view, a tenth of views
under 10) eq. (2)'s minimum over 3600 pairs of caps is often won by a chance match of two tiny
bags; the prior shrinks small bags' similarities towards 0. On the PSB train split (k-means
RootSIFT codebook, 1500 words) p = 40 raises nearest-neighbour precision from 0.41 to 0.50 at
Ω = 0 and from 0.59 to 0.61 at π/3, and moves Ω ≥ π by less than 0.015 either way
(``benchmarks/results/psb_train``). The prior is an option, not the paper's: every default here is 0.

View directions are unit vectors (n_views, 3) from the model's centre towards the viewpoint, in
the object frame; solid angles are in steradians.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass

import numpy as np

from cgdb_mj.errors import CgdbInputError

WORD_BITS = 64
"""Bits per packed word."""

FULL_SPHERE = 4.0 * math.pi
"""Solid angle of the whole sphere (sr): Cap_4π holds every view."""

PAPER_OMEGAS = (0.0, math.pi / 3.0, math.pi, 2.0 * math.pi, FULL_SPHERE)
"""Five solid angles from 0 to 4π (sr); the paper names 0, π/3, π and 4π among its five."""

# A view on a cap's boundary is inside: cosines within this of the boundary's count as on it.
_COS_TOL = 1e-9

# `match` streams the store in blocks of about this many uint64 words (256 KB: the AND's output
# stays in L2; 10-60 models of 60 caps × 24 words measured best, smaller pays numpy's call
# overhead) and turns popcounts into distances a group of blocks at a time, about this many
# bytes of popcounts (fewer numpy calls per model, still in L2).
_MATCH_BLOCK_WORDS = 1 << 15
_MATCH_GROUP_BYTES = 3 << 19
# Rows of bitsets per chunk in `cardinality`.
_CARDINALITY_ROWS = 1 << 16
# `CapIndex`: columns are counted about this many uint64 words at a time (32 KB of each, 2¹⁸
# caps; 2¹¹ to 2¹⁵ measured within 10%); the store is transposed this many 64-row groups at a
# time (two copies of 2 MB × w in flight).
_COLUMN_BLOCK_WORDS = 1 << 12
_TRANSPOSE_GROUPS = 1 << 12
_TRANSPOSE_MASKS = tuple((np.uint64(h), np.uint64(m)) for h, m in (
    (32, 0x00000000FFFFFFFF), (16, 0x0000FFFF0000FFFF), (8, 0x00FF00FF00FF00FF),
    (4, 0x0F0F0F0F0F0F0F0F), (2, 0x3333333333333333), (1, 0x5555555555555555)))

_BYTES_IN_16 = np.uint64(0x00FF00FF00FF00FF)
_SUM_16_LANES = np.uint64(0x0001000100010001)


def n_packed_words(n_words: int) -> int:
    """uint64 words holding a bag of n_words bits."""
    return -(-operator.index(n_words) // WORD_BITS)


def pack_bags(bags: np.ndarray) -> np.ndarray:
    """(..., k) bool bags → (..., ceil(k/64)) uint64 bitsets, bit j in word j // 64 at bit j % 64."""
    b = np.asarray(bags)
    if b.ndim < 1 or b.shape[-1] < 1:
        raise CgdbInputError(f"bags have shape {b.shape}: give (..., k) booleans with k >= 1 words")
    if b.dtype != bool:
        raise CgdbInputError(f"bags have dtype {b.dtype}: give booleans (presence of each word)")
    w = n_packed_words(b.shape[-1])
    packed = np.packbits(b, axis=-1, bitorder="little")
    out = np.zeros(b.shape[:-1] + (w * 8,), dtype=np.uint8)
    out[..., : packed.shape[-1]] = packed
    return out.view("<u8").astype(np.uint64, copy=False)


def unpack_bags(packed: np.ndarray, n_words: int) -> np.ndarray:
    """(..., w) uint64 bitsets → (..., n_words) bool bags (the inverse of pack_bags)."""
    p = _check_packed(packed, "packed bags")
    if n_packed_words(n_words) != p.shape[-1]:
        raise CgdbInputError(f"{p.shape[-1]} packed words cannot hold exactly {n_words} bits: give the codebook's size")
    raw = np.ascontiguousarray(p).astype("<u8", copy=False).view(np.uint8)
    return np.unpackbits(raw, axis=-1, count=n_words, bitorder="little").astype(bool)


def cardinality(packed: np.ndarray) -> np.ndarray:
    """(...) int64 number of set bits of (..., w) uint64 bitsets."""
    p = _check_packed(packed, "packed bags")
    rows = p.reshape(-1, p.shape[-1])
    out = np.empty(len(rows), dtype=np.int64)
    counts = _popcount_buffer(min(len(rows), _CARDINALITY_ROWS), p.shape[-1])
    for first in range(0, len(rows), _CARDINALITY_ROWS):
        chunk = rows[first : first + _CARDINALITY_ROWS]
        out[first : first + len(chunk)] = _popcount_rows(chunk, counts[: len(chunk)])
    return out.reshape(p.shape[:-1])


def _check_packed(x: np.ndarray, what: str) -> np.ndarray:
    x = np.asarray(x)
    if x.dtype != np.uint64 or x.ndim < 1 or x.shape[-1] < 1:
        raise CgdbInputError(
            f"{what}: dtype {x.dtype} and shape {x.shape}; give (..., w) uint64 from pack_bags, w >= 1")
    return x


def unit_directions(directions: np.ndarray) -> np.ndarray:
    """(n, 3) float64 unit vectors of (n >= 1, 3) directions, or CgdbInputError unless they are finite and non-zero."""
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3 or len(d) < 1:
        raise CgdbInputError(f"directions have shape {d.shape}: give (n, 3) finite non-zero directions, n >= 1")
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    if not (np.isfinite(d).all() and (norm > 0).all()):
        raise CgdbInputError("directions must be finite and non-zero")
    return d / norm


def check_omega(omega: float) -> float:
    """The solid angle as a float, or CgdbInputError unless it lies in [0, 4π] (sr)."""
    omega = float(omega)
    if not 0.0 <= omega <= FULL_SPHERE:
        raise CgdbInputError(f"omega={omega}: a cap's solid angle lies in [0, 4π] steradians")
    return omega


def _cos_half_angle(omega: float) -> float:
    return 1.0 - check_omega(omega) / (2.0 * math.pi)


def cap_members(directions: np.ndarray, omega: float) -> np.ndarray:
    """(n, n) bool: [v, u] is True when view u lies in the cap of solid angle omega (sr) around view v.

    directions: (n, 3) view directions (normalised here). A view on the cap's boundary is inside;
    every view is in its own cap.
    """
    d = unit_directions(directions)
    members = d @ d.T >= _cos_half_angle(omega) - _COS_TOL
    np.fill_diagonal(members, True)
    return members


def caps(packed_bags: np.ndarray, directions: np.ndarray, omega: float) -> np.ndarray:
    """CapSet_Ω: (..., n, w) uint64, row v the OR of the packed bags (..., n, w) of the views in v's cap."""
    p = _check_packed(packed_bags, "packed bags")
    members = cap_members(directions, omega)
    if p.ndim < 2 or p.shape[-2] != len(members):
        raise CgdbInputError(
            f"packed bags have shape {p.shape} for {len(members)} view directions: give (..., n_views, w)"
        )
    out = np.empty_like(p)
    for v, row in enumerate(members):  # one vectorised OR per view, over every model at once
        np.bitwise_or.reduce(p[..., row, :], axis=-2, out=out[..., v, :])
    return out


def cap(packed_bags: np.ndarray, directions: np.ndarray, v: int | np.ndarray, omega: float) -> np.ndarray:
    """Cap_Ω(v): (..., w) uint64 OR of the packed bags (..., n, w) of the views within the cap around v.

    v: a view index, or a (3,) direction (any direction: the views within omega of it are taken;
    when none is, the cap is empty).
    """
    p = _check_packed(packed_bags, "packed bags")
    d = unit_directions(directions)
    if p.ndim < 2 or p.shape[-2] != len(d):
        raise CgdbInputError(f"packed bags have shape {p.shape} for {len(d)} view directions: give (..., n_views, w)")
    if np.ndim(v) == 0:
        if not isinstance(v, (int, np.integer)):
            raise CgdbInputError(f"view {v!r}: give a view index (int) or a (3,) direction")
        i = int(v)
        if not 0 <= i < len(d):
            raise CgdbInputError(f"view {v} does not exist: give an index in [0, {len(d)})")
        centre = d[i]
    else:
        centre = unit_directions(np.reshape(v, (1, 3)))[0]
    row = d @ centre >= _cos_half_angle(omega) - _COS_TOL
    if np.ndim(v) == 0:
        row[i] = True
    return np.bitwise_or.reduce(p[..., row, :], axis=-2)


def distinguishable_omegas(directions: np.ndarray, nominal: tuple[float, ...] = PAPER_OMEGAS) -> tuple[float, ...]:
    """Solid angles (sr), one per nominal value, whose cap memberships all differ.

    The nominal values are taken in increasing order. One is kept when its membership
    (cap_members) differs from that of the value chosen before it; otherwise (or when an earlier
    value has moved past it) it moves up to the middle of the next range of solid angles over
    which membership is constant, between two successive view-to-view distances expressed as Ω,
    so that small perturbations of the directions do not change it. With the 60
    truncated-icosahedron viewpoints the paper's values 0, π/3, π, 2π, 4π are kept as they are
    (1, 4, 12, 30 and 60 views per cap).
    """
    d = unit_directions(directions)
    values = sorted(float(x) for x in nominal)
    # Ω at which view u joins the cap of view v, and the distinct such thresholds.
    joins = np.unique(np.round(2.0 * math.pi * (1.0 - np.clip(d @ d.T, -1.0, 1.0)), 12))
    joins = np.r_[joins[joins > 0], FULL_SPHERE]
    chosen: list[float] = []
    previous = None
    for omega in values:
        _cos_half_angle(omega)
        omega = max(omega, chosen[-1]) if chosen else omega  # an earlier value may have moved past it
        members = cap_members(d, omega)
        while previous is not None and np.array_equal(members, previous):
            later = joins[joins > omega + 1e-9]
            if later.size == 0:
                raise CgdbInputError(
                    f"only {len(chosen)} distinguishable solid angles up to {values[-1]:.4g} sr for these"
                    f" {len(d)} views: give fewer or smaller nominal values"
                )
            after = joins[joins > later[0] + 1e-9]
            omega = float(later[0] if after.size == 0 else 0.5 * (later[0] + after[0]))
            members = cap_members(d, omega)
        chosen.append(omega)
        previous = members
    return tuple(chosen)


def jaccard(a: np.ndarray, b: np.ndarray, prior: float = 0.0) -> np.ndarray:
    """Eq. (3): (...) float64 Jaccard distance of (..., w) uint64 bitsets, broadcasting; J(∅, ∅) = 1.
    ``prior`` > 0 (words): the shrunk distance 1 − |a ∩ b| / (|a ∪ b| + prior) (module docstring)."""
    a = _check_packed(a, "bitsets")
    b = _check_packed(b, "bitsets")
    prior = check_prior(prior)
    return jaccard_from_counts(*_intersections_unions(a, b), prior)


def _intersections_unions(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|a ∩ b| and |a ∪ b|, (...) int64, of (..., w) uint64 bitsets, broadcasting."""
    return (np.bitwise_count(a & b).sum(axis=-1, dtype=np.int64),
            np.bitwise_count(a | b).sum(axis=-1, dtype=np.int64))


def check_prior(prior: float) -> float:
    """The Jaccard prior as a float, or CgdbInputError unless it is finite and >= 0 (words)."""
    p = float(prior)
    if not (math.isfinite(p) and p >= 0):
        raise CgdbInputError(f"prior={prior!r}: give a finite number of words >= 0 (0 is eq. (3))")
    return p


def jaccard_from_counts(inter: np.ndarray, union: np.ndarray, prior: float = 0.0) -> np.ndarray:
    """(...) float64 distances from intersection and union counts (...) of bitsets (see `jaccard`).
    Two empty bitsets are at distance 1, not 0: sharing no word is no evidence of likeness, so an
    empty bag (a model whose views failed, a view with no feature) never matches at distance 0."""
    out = np.ones(np.shape(union), dtype=np.float64)
    denominator = np.add(union, prior, dtype=np.float64)
    np.divide(denominator - inter, denominator, out=out, where=denominator > 0)
    return out


def capset_cap_distance(capset: np.ndarray, cap: np.ndarray, prior: float = 0.0) -> np.ndarray:
    """Eq. (1): D(A, b) = min over a ∈ A of J(a, b). capset (..., m, w), cap (..., w) uint64 → (...) float64."""
    return jaccard(capset, np.asarray(cap)[..., None, :], prior).min(axis=-1)


def capset_distance(capset_a: np.ndarray, capset_b: np.ndarray, prior: float = 0.0) -> np.ndarray:
    """Eq. (2): D(A, B) = min over a ∈ A, b ∈ B of J(a, b). (..., m, w) and (..., n, w) uint64 → (...) float64."""
    a = np.asarray(capset_a)[..., :, None, :]
    b = np.asarray(capset_b)[..., None, :, :]
    return jaccard(a, b, prior).min(axis=(-2, -1))


def best_view(cap: np.ndarray, capset: np.ndarray) -> np.ndarray:
    """Eq. (4): (...) int64 index of the cap m of capset (..., m, w) maximising |c ∩ m| for the cap c (w,).

    Ties go to the smaller |c ∪ m| (the smaller Jaccard distance), then to the lower index.
    """
    c = _check_packed(cap, "the cap")
    m = _check_packed(capset, "the CapSet")
    return _best_view_from_counts(*_intersections_unions(m, c), c.shape[-1])


def _best_view_from_counts(inter: np.ndarray, union: np.ndarray, w: int) -> np.ndarray:
    # Largest |c ∩ m| first, then the smallest |c ∪ m| (at most 64 w): one integer, lexicographic.
    return np.argmax(inter * (w * WORD_BITS + 1) - union, axis=-1)


@dataclass(frozen=True)
class Match:
    """The k nearest models to a Cap, nearest first (ties to the lower model index).

    models: (k,) int64 indices into the store. distances: (k,) float64 D(A, c) of eq. (1).
    views: (k,) int64 the best-matching view of each model by eq. (4) (`best_view`).
    """

    models: np.ndarray
    distances: np.ndarray
    views: np.ndarray


def _popcount_buffer(rows: int, w: int) -> np.ndarray:
    """Zeroed (rows, w rounded up to 8) uint8 popcounts: the padding stays zero for the SWAR row sum."""
    return np.zeros((rows, -(-w // 8) * 8), dtype=np.uint8)


def _popcount_rows(words: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(rows,) int64 set bits per row of (rows, w) uint64, using counts (rows, w8) from _popcount_buffer."""
    w = words.shape[1]
    np.bitwise_count(words, out=counts[:, :w])
    return _row_sums(counts)


def _row_sums(counts: np.ndarray) -> np.ndarray:
    """(rows,) int64 row sums of (rows, w8) uint8 popcounts (at most 64 each), w8 a multiple of 8.

    Eight popcounts are summed per uint64 lane (SWAR): numpy's reduction over a short last axis
    pays a loop per row, while these whole-array operations do not.
    """
    if counts.shape[1] > 512:
        return counts.sum(axis=1, dtype=np.int64)
    lanes = np.ascontiguousarray(counts).view(np.uint64)
    total = None
    for g in range(0, lanes.shape[1], 3):
        # Up to three popcounts of at most 64 per byte: no carry between bytes.
        group = lanes[:, g] + lanes[:, g + 1] if g + 1 < lanes.shape[1] else lanes[:, g].copy()
        if g + 2 < lanes.shape[1]:
            group += lanes[:, g + 2]
        high = group >> np.uint64(8)
        high &= _BYTES_IN_16
        group &= _BYTES_IN_16
        group += high  # four 16-bit lanes
        if total is None:
            total = group
        else:
            total += group
    # The four 16-bit lanes' sum (at most 2¹⁵ for w8 <= 512) lands in the top 16 bits.
    total *= _SUM_16_LANES
    total >>= np.uint64(48)
    return total.view(np.int64)


def _best_similarities(
    c: np.ndarray, c_size: int, m: np.ndarray, sizes: np.ndarray | None, prior: float
) -> np.ndarray:
    """(n_models,) max over caps j of |c ∩ m[i, j]| / (|c ∪ m[i, j]| + prior) = 1 − J_prior, for a
    non-empty c of c_size bits.

    sizes: |m| (n_models, n_caps), or None to count them in the same pass (while each block is
    still in cache after the AND). The ratios are float32 when that keeps their order exact: two
    different ratios of integers up to 64 w differ by at least 1 / (64 w)², above float32's
    resolution for 64 w < 2¹², and equal ratios round alike (float64 with a non-zero prior).
    """
    n_models, n_caps, w = m.shape
    out = np.empty(n_models, dtype=_ratio_dtype(w, prior))
    flat = m.reshape(-1)
    block_models = max(1, _MATCH_BLOCK_WORDS // (n_caps * w))
    group_models = block_models * max(1, _MATCH_GROUP_BYTES // (block_models * n_caps * -(-w // 8) * 8))
    tiled = np.tile(c, block_models * n_caps)
    anded = np.empty(block_models * n_caps * w, dtype=np.uint64)
    inter_counts = _popcount_buffer(group_models * n_caps, w)
    size_counts = _popcount_buffer(group_models * n_caps, w) if sizes is None else None
    for group in range(0, n_models, group_models):
        group_end = min(group + group_models, n_models)
        # Popcounts of c & m for the group, a block at a time: the store is read once.
        for first in range(group, group_end, block_models):
            last = min(first + block_models, group_end)
            n = (last - first) * n_caps * w
            block = flat[first * n_caps * w : last * n_caps * w]
            rows = slice((first - group) * n_caps, (last - group) * n_caps)
            np.bitwise_and(block, tiled[:n], out=anded[:n])
            np.bitwise_count(anded[:n].reshape(-1, w), out=inter_counts[rows, :w])
            if size_counts is not None:
                np.bitwise_count(block.reshape(-1, w), out=size_counts[rows, :w])
        n_rows = (group_end - group) * n_caps
        inter = _row_sums(inter_counts[:n_rows])
        m_size = sizes[group:group_end].reshape(-1) if size_counts is None else _row_sums(size_counts[:n_rows])
        _best_ratios(inter, m_size, c_size, prior, n_caps, out[group:group_end])
    return out


def check_k(k: int) -> int:
    """k as an int, or CgdbInputError unless it asks for at least one model."""
    k = operator.index(k)
    if k < 1:
        raise CgdbInputError(f"k={k}: ask for at least one model")
    return k


def _check_sizes(sizes: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``sizes`` as an array, or CgdbInputError unless they can be cardinality(m) of CapSets m."""
    sizes = np.asarray(sizes)
    n_models, n_caps = m.shape[:2]
    if sizes.shape != (n_models, n_caps) or not np.issubdtype(sizes.dtype, np.integer):
        raise CgdbInputError(
            f"sizes have shape {sizes.shape} and dtype {sizes.dtype}: give cardinality(capsets),"
            f" ({n_models}, {n_caps}) integers"
        )
    if np.issubdtype(sizes.dtype, np.unsignedinteger):
        sizes = sizes.astype(np.int64)  # unions are counted in signed integers
    # A cheap guard against the sizes of other bits (the views' bags, another Ω's caps).
    ends = [0, n_models - 1]
    if not np.array_equal(sizes[ends], cardinality(m[ends])):
        raise CgdbInputError(
            "sizes do not count the bits of these CapSets: give cardinality(capsets) of the same Ω's caps"
        )
    return sizes


def _ratio_dtype(w: int, prior: float) -> type[np.floating]:
    """float32 where it ranks the similarities of w-word bitsets exactly (see `_best_similarities`)."""
    return np.float32 if WORD_BITS * w < 1 << 12 and prior == 0 else np.float64


def _best_ratios(
    inter: np.ndarray, m_size: np.ndarray, c_size: int, prior: float, n_caps: int, out: np.ndarray
) -> None:
    """out (n_models,) = max over each model's n_caps caps of |c ∩ m| / (|c ∪ m| + prior), from the
    (n_models * n_caps,) counts |c ∩ m| and |m|, in out's dtype."""
    union = c_size - inter
    union += m_size
    ratio = np.divide(inter, union + prior if prior else union, dtype=out.dtype)
    np.maximum.reduce(ratio.reshape(-1, n_caps), axis=1, out=out)


def match(
    cap: np.ndarray, capsets: np.ndarray, k: int = 10, *, sizes: np.ndarray | None = None, prior: float = 0.0
) -> Match:
    """The k models whose CapSets are nearest to a Cap by eq. (1), each with its best view by eq. (4).

    cap: (w,) uint64 the sensed Cap. capsets: (n_models, n_caps, w) uint64, C-contiguous (a copy
    is made otherwise). sizes: (n_models, n_caps) int, cardinality(capsets) of these very caps
    (not of the views' bags), which a store keeps per Ω to spare the scan a popcount per word;
    counted in the same pass when not given. prior: the Jaccard prior in words (module
    docstring; 0, the default, is eq. (3)). One brute-force pass over the store in blocks of
    models: |c ∩ m| by popcount, |c ∪ m| = |c| + |m| − |c ∩ m|.
    """
    c = _check_packed(cap, "the cap")
    m = _check_packed(capsets, "the CapSets")
    if c.ndim != 1 or m.ndim != 3 or m.shape[2] != c.shape[0] or m.shape[0] < 1 or m.shape[1] < 1:
        raise CgdbInputError(
            f"cap {c.shape} and CapSets {m.shape}: give a (w,) cap and (n_models, n_caps, w) CapSets of the same w"
        )
    k, prior = check_k(k), check_prior(prior)
    n_models, n_caps, w = m.shape
    k = min(k, n_models)
    if sizes is not None:
        sizes = _check_sizes(sizes, m)
    m = np.ascontiguousarray(m)
    c_size = int(np.bitwise_count(c).sum())

    if c_size == 0:
        key = _empty_cap_key(sizes if sizes is not None else cardinality(m), prior)
    else:
        key = -_best_similarities(c, c_size, m, sizes, prior)
    nearest = _nearest(key, k)
    return _described(nearest, *_intersections_unions(m[nearest], c), w, prior)


class CapIndex:
    """CapSets laid out for matching Caps of few words, with the same results as `match`.

    A Cap sensed from a few views holds tens to a few hundred words of a 1500-word codebook, and
    |c ∩ m| depends only on the bits of m at c's words. The index keeps the CapSets as one bitset
    per codebook word over every cap of every model (bit r of word j's bitset: cap r holds word
    j), so a match reads only c's words' bitsets (a tenth of the store for 150 words) and counts,
    per cap, how many of them hold it with a carry-save adder tree of bitwise operations. On
    10,000 models × 60 caps × 1500 words a 75-word Cap takes 5 ms and a 200-word one 9 ms,
    against the scan's 20 ms (``benchmarks/bench_matching.py``). A Cap of more than half the
    words is counted through the words it lacks instead, so no match reads more than half the
    columns (those of words some cap holds). Building the index costs a bit transposition of
    the store (0.15 s per 1000 models × 60 caps × 1500 words); it takes the store's memory (the
    bits, rounded up to 64 caps) and keeps no reference to the CapSets it was built from.

    capsets: (n_models, n_caps, w) uint64; sizes: optional cardinality(capsets), checked in full
    (the index counts them anyway; a wrong count would give wrong distances).
    """

    def __init__(self, capsets: np.ndarray, sizes: np.ndarray | None = None):
        m = _check_packed(capsets, "the CapSets")
        if m.ndim != 3 or min(m.shape) < 1:
            raise CgdbInputError(f"CapSets {m.shape}: give (n_models, n_caps, w) uint64 bitsets")
        m = np.ascontiguousarray(m)
        self.shape = m.shape
        self.sizes = cardinality(m)
        # The matches' distances and views come from the sizes: given ones must count every cap
        # (a full check costs a popcount of the store, little beside the transposition).
        if sizes is not None and not np.array_equal(_check_sizes(sizes, m), self.sizes):
            raise CgdbInputError("sizes do not count the bits of these CapSets: give cardinality(capsets)")
        self.columns = _transpose_bits(m.reshape(-1, m.shape[2]))
        self._sizes32 = self.sizes.reshape(-1).astype(np.int32, copy=False)
        # Words no cap holds (the codebook's padding bits, unused words) add nothing to any count.
        self._held = self.columns.any(axis=1)

    def __len__(self) -> int:
        return self.shape[0]

    def capsets(self, models: np.ndarray) -> np.ndarray:
        """The CapSets (len(models), n_caps, w) uint64 of the models at indices ``models``."""
        n_models, n_caps, w = self.shape
        idx = np.asarray(models)
        if idx.ndim != 1 or not (np.issubdtype(idx.dtype, np.integer) or idx.size == 0):
            raise CgdbInputError(f"models {idx.dtype} of shape {idx.shape}: give a 1-D array of model indices")
        idx = idx.astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= n_models):
            raise CgdbInputError(f"models {idx.min()}..{idx.max()}: the index holds models 0..{n_models - 1}")
        groups, bits = self._groups(idx)
        # The bit transposition is its own inverse: transposing the groups' columns back gives their rows.
        back = _transpose_bits(np.ascontiguousarray(self.columns[:, groups]))
        return back[bits].reshape(len(idx), n_caps, w)

    def _groups(self, models: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The column groups (uint64 indices) holding the caps of ``models``, and where each cap's bit
        lies among those groups' bits, model by model."""
        n_caps = self.shape[1]
        rows = (models[:, None] * n_caps + np.arange(n_caps)).reshape(-1)
        groups, where = np.unique(rows // WORD_BITS, return_inverse=True)
        return groups, where * WORD_BITS + rows % WORD_BITS

    def match(self, cap: np.ndarray, k: int = 10, *, prior: float = 0.0) -> Match:
        """`match(cap, capsets, k, prior=prior)`: the k models nearest to a Cap by eq. (1), each with
        its best view by eq. (4), the same models, distances and views."""
        c = _check_packed(cap, "the cap")
        n_models, n_caps, w = self.shape
        if c.shape != (w,):
            raise CgdbInputError(f"cap {c.shape}: give a ({w},) uint64 cap, as the CapSets' caps")
        k, prior = check_k(k), check_prior(prior)
        k = min(k, n_models)
        in_cap = unpack_bags(c, WORD_BITS * w).astype(bool)
        c_size = int(in_cap.sum())
        if c_size == 0:
            nearest = _nearest(_empty_cap_key(self.sizes, prior), k)
            return _described(nearest, np.zeros((k, n_caps), np.int64), self.sizes[nearest].astype(np.int64), w, prior)
        # A Cap holding more of the held words than it lacks is counted through the words it lacks,
        # |c ∩ m| = |m| − |m ∩ ¬c|, so that no match reads more than half the held columns.
        held_in = int((in_cap & self._held).sum())
        lacking = held_in > int(self._held.sum()) - held_in
        words = np.flatnonzero((in_cap != lacking) & self._held)
        # Blocks of whole models, so that each block's counts turn into its models' similarities
        # while still in cache.
        step = n_caps // math.gcd(WORD_BITS, n_caps)
        block = max(step, _COLUMN_BLOCK_WORDS // step * step)
        inter = np.empty(block * WORD_BITS, dtype=np.int32)
        best = np.empty(n_models, dtype=_ratio_dtype(w, prior))
        for first in range(0, self.columns.shape[1], block):
            last = min(first + block, self.columns.shape[1])
            counts = inter[: (last - first) * WORD_BITS]
            counts[:] = 0
            _add_column_counts([self.columns[j, first:last] for j in words], counts)
            models = slice(first * WORD_BITS // n_caps, min(last * WORD_BITS // n_caps, n_models))
            rows = (models.stop - models.start) * n_caps
            sizes = self._sizes32[models.start * n_caps : models.stop * n_caps]
            if lacking:
                np.subtract(sizes, counts[:rows], out=counts[:rows])
            _best_ratios(counts[:rows], sizes, c_size, prior, n_caps, best[models])
        nearest = _nearest(-best, k)
        # The nearest models' intersections counted again, from their caps' groups of columns only.
        groups, bits = self._groups(nearest)
        counts = np.zeros(len(groups) * WORD_BITS, dtype=np.int32)
        _add_column_counts(list(self.columns[np.ix_(words, groups)]), counts)
        m_size = self.sizes[nearest].astype(np.int64)
        inter = counts[bits].reshape(k, n_caps).astype(np.int64)
        if lacking:
            inter = m_size - inter
        return _described(nearest, inter, c_size + m_size - inter, w, prior)


def _transpose_bits(rows: np.ndarray) -> np.ndarray:
    """(64 w, ceil(n / 64)) uint64 column bitsets of (n, w) uint64 row bitsets: bit r % 64 of
    word r // 64 of column j is bit j of row r."""
    n, w = rows.shape
    groups = -(-n // WORD_BITS)
    out = np.empty((WORD_BITS * w, groups), dtype=np.uint64)
    for first in range(0, groups, _TRANSPOSE_GROUPS):
        last = min(first + _TRANSPOSE_GROUPS, groups)
        block = rows[first * WORD_BITS : last * WORD_BITS]
        if len(block) < (last - first) * WORD_BITS:  # the last rows, padded to a whole group
            block = np.concatenate([block, np.zeros(((last - first) * WORD_BITS - len(block), w), np.uint64)])
        # (groups, w, 64): each 64 × 64 bit matrix (64 rows' word i) transposed in place by swapping
        # ever smaller off-diagonal blocks.
        # A copy always: with w = 1 the transposed view is already contiguous and would be the input.
        a = block.reshape(last - first, WORD_BITS, w).transpose(0, 2, 1).copy()
        for half, mask in _TRANSPOSE_MASKS:
            pairs = a.reshape(last - first, w, WORD_BITS // (2 * half), 2, half)
            low, high = pairs[..., 0, :], pairs[..., 1, :]
            t = low >> half
            t ^= high
            t &= mask
            high ^= t
            t <<= half
            low ^= t
        out[:, first:last] = a.reshape(last - first, w * WORD_BITS).T
    return out


def _add_column_counts(columns: list[np.ndarray], counts: np.ndarray) -> None:
    """Add to counts (64 n,) int32 how many of the (n,) uint64 bitsets ``columns`` hold each bit.

    A carry-save adder tree: three bitsets of one binary digit become their sum at that digit and
    their carry at the next, until one bitset per digit is left, the count's digits.
    """
    level, digit = list(columns), 0
    while level:
        carries = []
        while len(level) >= 3:
            a, b, c = level.pop(), level.pop(), level.pop()
            partial = a ^ b
            carry = a & b
            carry |= partial & c
            partial ^= c
            carries.append(carry)
            level.append(partial)
        if len(level) == 2:
            a, b = level.pop(), level.pop()
            carries.append(a & b)
            level.append(a ^ b)
        bits = np.unpackbits(level[0].view(np.uint8), bitorder="little")
        counts += np.left_shift(bits, digit, dtype=np.int32)
        level, digit = carries, digit + 1


def _empty_cap_key(sizes: np.ndarray, prior: float) -> np.ndarray:
    """`_nearest`'s key for an empty Cap: J(∅, m) is 1 for every m (two empty sets too:
    `jaccard_from_counts`), so no intersections need counting."""
    return np.zeros(len(sizes))


def _nearest(key: np.ndarray, k: int) -> np.ndarray:
    """Indices of the k smallest ``key`` values, in increasing order (ties to the lower index)."""
    cut = np.partition(key, k - 1)[k - 1]
    candidates = np.flatnonzero(key <= cut)
    return candidates[np.lexsort((candidates, key[candidates]))[:k]]


def _described(nearest: np.ndarray, inter: np.ndarray, union: np.ndarray, w: int, prior: float) -> Match:
    """The Match of models ``nearest`` from |c ∩ m| and |c ∪ m| (k, n_caps) of their caps (bitsets
    of w words): eq. (1)'s distances, computed as `jaccard` computes them, and eq. (4)'s best views."""
    # Models are ranked by −(1 − J), whose order is exactly that of J.
    return Match(nearest.astype(np.int64), jaccard_from_counts(inter, union, prior).min(axis=-1),
                 _best_view_from_counts(inter, union, w).astype(np.int64))
