"""Packed bags, Cap/CapSet on view directions, the Jaccard distance and eq. (1), (2), (4), and matching."""

from __future__ import annotations

import gc
import itertools
import math
import weakref

import numpy as np
import pytest
from scipy.spatial.distance import jaccard as scipy_jaccard

from cgdb_mj import descriptors
from cgdb_mj.descriptors import (
    FULL_SPHERE,
    CapIndex,
    PAPER_OMEGAS,
    best_view,
    cap,
    cap_members,
    capset_cap_distance,
    capset_distance,
    caps,
    cardinality,
    distinguishable_omegas,
    jaccard,
    match,
    pack_bags,
    unpack_bags,
)
from cgdb_mj.errors import CgdbInputError


def truncated_icosahedron() -> np.ndarray:
    """(60, 3) unit directions to the vertices.

    The vertices: even permutations of (0, ±1, ±3φ), (±1, ±(2+φ), ±2φ), (±φ, ±2, ±φ³).
    """
    phi = (1 + math.sqrt(5)) / 2
    points = set()
    for base in [(0.0, 1.0, 3 * phi), (1.0, 2 + phi, 2 * phi), (phi, 2.0, phi**3)]:
        for shift in range(3):
            p = base[shift:] + base[:shift]
            for signs in itertools.product((1, -1), repeat=3):
                points.add(tuple(s * c for s, c in zip(signs, p)))
    d = np.array(sorted(points))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    a = math.pi * (3 - math.sqrt(5)) * i
    r = np.sqrt(1 - z**2)
    return np.stack([r * np.cos(a), r * np.sin(a), z], axis=1)


def icosahedron() -> np.ndarray:
    phi = (1 + math.sqrt(5)) / 2
    signs = itertools.product((1, -1), repeat=2)
    d = np.array([p for a, b in signs for p in ([0, a, b * phi], [a, b * phi, 0], [b * phi, 0, a])], float)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


VIEWS = truncated_icosahedron()


def random_bags(rng, shape, k=1500, density=0.05):
    return rng.random(shape + (k,)) < density


def test_truncated_icosahedron_fixture_has_60_vertices_with_3_equal_nearest():
    assert VIEWS.shape == (60, 3) and len(np.unique(VIEWS.round(9), axis=0)) == 60
    g = np.sort(VIEWS @ VIEWS.T, axis=1)[:, ::-1]
    np.testing.assert_allclose(g[:, 1:4], g[0, 1], atol=1e-12)
    assert (g[:, 4] < g[0, 1] - 1e-3).all()


@pytest.mark.parametrize("k", [1, 63, 64, 65, 1500])
def test_pack_unpack_roundtrip_and_bit_layout(k):
    rng = np.random.default_rng(k)
    bags = random_bags(rng, (3, 4), k, 0.3)
    packed = pack_bags(bags)
    assert packed.dtype == np.uint64 and packed.shape == (3, 4, -(-k // 64))
    np.testing.assert_array_equal(unpack_bags(packed, k), bags)
    np.testing.assert_array_equal(cardinality(packed), bags.sum(axis=-1))
    one = np.zeros(k, dtype=bool)
    one[k - 1] = True
    assert pack_bags(one)[(k - 1) // 64] == np.uint64(1) << np.uint64((k - 1) % 64)


def test_cap_0_is_the_view_itself_and_cap_4pi_the_or_of_all_views():
    rng = np.random.default_rng(0)
    bags = random_bags(rng, (60,), density=0.02)
    packed = pack_bags(bags)
    np.testing.assert_array_equal(caps(packed, VIEWS, 0.0), packed)
    full = caps(packed, VIEWS, FULL_SPHERE)
    np.testing.assert_array_equal(unpack_bags(full, 1500), np.broadcast_to(bags.any(axis=0), (60, 1500)))
    np.testing.assert_array_equal(cap(packed, VIEWS, 17, 0.0), packed[17])
    np.testing.assert_array_equal(cap(packed, VIEWS, np.array([0.0, 0.0, 1.0]), FULL_SPHERE), full[0])
    # A direction between views, with a cap too small to reach any: an empty bag.
    between = VIEWS[0] + VIEWS[np.argsort(-(VIEWS @ VIEWS[0]))[1]]  # 11.6° from its two nearest views
    assert not cap(packed, VIEWS, between, 0.01).any()


def test_cap_members_follow_the_solid_angle():
    # π/3 sr is a cap of half-angle acos(5/6) ≈ 33.6°: the view and its 3 neighbours (23.3° away).
    m = cap_members(VIEWS, math.pi / 3)
    assert (m.sum(axis=1) == 4).all()
    nearest3 = np.argsort(-(VIEWS @ VIEWS.T), axis=1)[:, :4]
    assert all(set(np.flatnonzero(m[v])) == set(nearest3[v]) for v in range(60))
    # A hemisphere (2π sr) holds the views at most 90° away.
    np.testing.assert_array_equal(cap_members(VIEWS, 2 * math.pi), VIEWS @ VIEWS.T >= -1e-9)
    with pytest.raises(CgdbInputError, match="solid angle"):
        cap_members(VIEWS, 13.0)


@pytest.mark.parametrize("omega", [0.3, 1.2, math.pi, 5.0, 9.0])
def test_caps_are_the_or_over_cap_members_for_every_model(omega):
    rng = np.random.default_rng(1)
    views = fibonacci_sphere(60)
    bags = random_bags(rng, (5, 60), k=200, density=0.03)
    got = caps(pack_bags(bags), views, omega)
    m = cap_members(views, omega)
    expected = (m[None, :, :, None] & bags[:, None, :, :]).any(axis=2)
    np.testing.assert_array_equal(unpack_bags(got, 200), expected)
    for v in (0, 31):
        np.testing.assert_array_equal(cap(pack_bags(bags), views, v, omega), got[:, v])
        np.testing.assert_array_equal(cap(pack_bags(bags), views, views[v] * 3.0, omega), got[:, v])


def test_distinguishable_omegas_keep_the_paper_values_on_the_truncated_icosahedron():
    omegas = distinguishable_omegas(VIEWS)
    assert omegas == PAPER_OMEGAS
    sizes = [cap_members(VIEWS, o).sum(axis=1) for o in omegas]
    assert [s[0] for s in sizes] == [1, 4, 12, 30, 60]
    assert all((s == s[0]).all() for s in sizes)  # every vertex sees the same neighbourhood


def test_distinguishable_omegas_move_up_when_a_value_adds_no_view():
    views = icosahedron()  # neighbours 63.4° apart: Ω = 2π(1 − 1/√5) ≈ 3.47 sr
    omegas = distinguishable_omegas(views, (0.0, math.pi / 3, FULL_SPHERE))
    assert omegas[0] == 0.0 and omegas[2] == FULL_SPHERE
    assert 2 * math.pi * (1 - 1 / math.sqrt(5)) < omegas[1] < 2 * math.pi * (1 + 1 / math.sqrt(5))
    members = [cap_members(views, o) for o in omegas]
    assert all(not np.array_equal(a, b) for a, b in itertools.combinations(members, 2))
    with pytest.raises(CgdbInputError, match="distinguishable"):
        distinguishable_omegas(views)  # 12 views allow only 4 different caps


def test_jaccard_matches_scipy_on_random_bitsets():
    rng = np.random.default_rng(2)
    a = random_bags(rng, (40,), k=300, density=0.1)
    b = random_bags(rng, (40,), k=300, density=0.3)
    a[0] = b[0] = False  # empty ∪ empty
    a[1] = b[1]
    got = jaccard(pack_bags(a), pack_bags(b))
    expected = [scipy_jaccard(x, y) for x, y in zip(a, b)]
    np.testing.assert_allclose(got[1:], expected[1:], rtol=0, atol=1e-15)
    # scipy gives two empty sets distance 0; here they share no word, so they are at distance 1.
    assert got[0] == 1.0 and got[1] == 0.0
    assert jaccard(pack_bags(a)[:, None], pack_bags(b)[None]).shape == (40, 40)


def test_eq1_is_the_min_over_the_capset_and_eq2_the_min_over_pairs():
    rng = np.random.default_rng(3)
    a = pack_bags(random_bags(rng, (6, 60), k=500, density=0.05))
    b = pack_bags(random_bags(rng, (60,), k=500, density=0.05))
    d1 = capset_cap_distance(a, b[7])
    np.testing.assert_array_equal(d1, [min(jaccard(m, b[7]) for m in model) for model in a])
    d2 = capset_distance(a, b)
    np.testing.assert_array_equal(d2, [min(capset_cap_distance(model, c) for c in b) for model in a])
    # Eq. (2) is symmetric, zero on itself, and no larger than eq. (1) for any of B's caps.
    np.testing.assert_array_equal(d2, capset_distance(b, a))
    np.testing.assert_array_equal(capset_distance(a, a), 0.0)
    assert (d2 <= capset_cap_distance(a, b[0])).all()


def test_best_view_maximises_the_intersection_then_minimises_the_union():
    c = pack_bags(np.array([1, 1, 1, 0, 0, 0], bool))
    capset = pack_bags(np.array([
        [1, 0, 0, 0, 0, 0],
        [1, 1, 0, 1, 1, 1],  # |∩| = 2, |∪| = 6
        [0, 1, 1, 0, 0, 1],  # |∩| = 2, |∪| = 4: wins the tie
        [0, 1, 1, 0, 0, 1],  # the same: the lower index wins
    ], bool))
    assert best_view(c, capset) == 2
    assert best_view(c, np.stack([capset, capset[::-1]])).tolist() == [2, 0]


def model_store(rng, n_models, k=1500, omega=math.pi):
    """(n_models, 60, w) CapSets_Ω of random views, each word present with probability 1/64."""
    w = -(-k // 64)
    bits = rng.integers(0, 2**64, size=(6, n_models, 60, w), dtype=np.uint64)
    packed = np.bitwise_and.reduce(bits, axis=0)
    packed[..., -1] &= np.uint64((1 << (k - 64 * (w - 1))) - 1)  # no bit beyond word k - 1
    return caps(packed, VIEWS, omega)


def test_matching_a_models_own_cap_returns_it_first_with_its_view():
    rng = np.random.default_rng(4)
    store = model_store(rng, 300)
    for model, view in [(37, 11), (0, 0), (299, 59)]:
        result = match(store[model, view], store, 5)
        assert result.models[0] == model
        assert result.distances[0] == 0.0
        assert result.views[0] == view
        assert (np.diff(result.distances) >= 0).all()


@pytest.mark.parametrize("k_words", [1500, 1024, 100, 64 * 9])  # the SWAR row sum (w = 24, 16), the plain sum
def test_match_ranks_the_whole_store_like_eq1(k_words):
    rng = np.random.default_rng(5)
    store = model_store(rng, 1500, k=k_words)  # more models than one scan group
    query = pack_bags(random_bags(rng, (), k=k_words, density=0.2))
    exact = capset_cap_distance(store, query)
    order = np.lexsort((np.arange(len(store)), exact))
    result = match(query, store, 25)
    np.testing.assert_array_equal(result.models, order[:25])
    np.testing.assert_array_equal(result.distances, exact[order[:25]])
    np.testing.assert_array_equal(result.views, best_view(query, store[order[:25]]))
    again = match(query, store, 25, sizes=cardinality(store))
    np.testing.assert_array_equal(again.models, result.models)
    everything = match(query, store[:7], 100)
    np.testing.assert_array_equal(everything.models, order[np.isin(order, np.arange(7))])


def test_match_with_an_empty_cap_and_bad_input():
    rng = np.random.default_rng(6)
    store = model_store(rng, 20)
    store[13, 4] = 0
    empty = np.zeros(store.shape[-1], np.uint64)
    result = match(empty, store, 3)
    # An empty Cap is at distance 1 from everything, an empty stored cap (model 13's view 4) too.
    np.testing.assert_array_equal(result.distances, 1.0)
    np.testing.assert_array_equal(result.models, [0, 1, 2])
    store[13] = 0  # a model whose views failed: every bag empty
    assert match(empty, store, 20).distances.min() == 1.0
    assert 13 not in match(empty, store, 3).models
    with pytest.raises(CgdbInputError, match="same w"):
        match(empty[:-1], store, 3)
    with pytest.raises(CgdbInputError, match="k=0"):
        match(empty, store, 0)
    with pytest.raises(CgdbInputError, match="w >= 1"):
        cardinality(np.zeros((3, 0), np.uint64))
    with pytest.raises(CgdbInputError, match="view index"):
        cap(store[0], VIEWS, 1.0, np.pi)
    with pytest.raises(CgdbInputError, match="sizes"):
        match(empty, store, 3, sizes=np.zeros((20, 59), int))
    with pytest.raises(CgdbInputError, match="same Ω"):
        match(store[0, 0], store, 3, sizes=cardinality(model_store(rng, 20, omega=0.0)))
    int32_sizes = cardinality(store).astype(np.int32)  # as a store may keep them
    with_sizes = match(store[2, 3], store, 3, sizes=int32_sizes)
    np.testing.assert_array_equal(with_sizes.models, match(store[2, 3], store, 3).models)


@pytest.mark.parametrize("k_words", [1500, 100, 64 * 9])
def test_the_cap_index_matches_exactly_like_the_scan(k_words, monkeypatch):
    # Small blocks so that the counts and the transposition cross block boundaries.
    monkeypatch.setattr(descriptors, "_COLUMN_BLOCK_WORDS", 7)
    monkeypatch.setattr(descriptors, "_TRANSPOSE_GROUPS", 5)
    rng = np.random.default_rng(8)
    store = model_store(rng, 1501, k=k_words)  # 90060 caps: not a multiple of 64
    store[3, 7] = 0
    store[..., 0] &= ~np.uint64(1 << 5)  # a word no cap holds
    index = CapIndex(store)
    queries = [pack_bags(random_bags(rng, (), k=k_words, density=d)) for d in (0.03, 0.08, 0.15, 0.4, 0.9)]
    every = np.ones(k_words, bool)
    but_unheld = every.copy()
    but_unheld[5] = False
    queries += [pack_bags(every), pack_bags(but_unheld), store[42, 9], np.zeros(store.shape[-1], np.uint64)]
    for query in queries:
        for prior in (0.0, 20.0):
            expected, found = match(query, store, 12, prior=prior), index.match(query, 12, prior=prior)
            np.testing.assert_array_equal(found.models, expected.models)
            np.testing.assert_array_equal(found.distances, expected.distances)
            np.testing.assert_array_equal(found.views, expected.views)
    assert index.match(store[42, 9], 1).models[0] == 42
    np.testing.assert_array_equal(index.match(queries[1], 5000).models, match(queries[1], store, 5000).models)


def test_the_cap_index_stands_alone_and_gives_back_any_models_capsets():
    rng = np.random.default_rng(11)
    store = model_store(rng, 300, k=500)
    copy = store.copy()
    alive = weakref.ref(copy)
    index = CapIndex(copy)
    del copy
    gc.collect()
    assert alive() is None  # the index keeps no reference to the CapSets
    np.testing.assert_array_equal(index.capsets([299, 0, 17, 17]), store[[299, 0, 17, 17]])
    np.testing.assert_array_equal(index.capsets(np.arange(300)), store)
    np.testing.assert_array_equal(index.match(store[17, 3], 4).models, match(store[17, 3], store, 4).models)
    with pytest.raises(CgdbInputError, match="models"):
        index.capsets([300])
    with pytest.raises(CgdbInputError, match="model indices"):
        index.capsets([1.5])
    wrong = cardinality(store)
    wrong[150, 2] += 1  # a middle model's: every size counts
    with pytest.raises(CgdbInputError, match="count the bits"):
        CapIndex(store, wrong)


def test_the_cap_index_leaves_its_capsets_as_they_are():
    rng = np.random.default_rng(12)
    store = model_store(rng, 32, k=40)  # one uint64 per cap, 32 x 60 caps: whole 64-row groups
    store.flags.writeable = False
    before = store.copy()
    index = CapIndex(store)
    np.testing.assert_array_equal(store, before)
    np.testing.assert_array_equal(index.capsets(np.arange(32)), before)


def test_the_cap_index_columns_hold_each_words_caps():
    rng = np.random.default_rng(9)
    store = model_store(rng, 7, k=200)  # 420 caps
    index = CapIndex(store)
    held = unpack_bags(store.reshape(-1, store.shape[-1]), 200)  # (caps, words)
    columns = unpack_bags(index.columns, 64 * index.columns.shape[1])[:, : len(held)]
    np.testing.assert_array_equal(columns[:200], held.T)
    assert not columns[200:].any()


def test_the_cap_index_rejects_bad_input():
    rng = np.random.default_rng(10)
    store = model_store(rng, 5)
    index = CapIndex(store)
    with pytest.raises(CgdbInputError, match="cap"):
        index.match(store[0, 0, :-1])
    with pytest.raises(CgdbInputError, match="k=0"):
        index.match(store[0, 0], 0)
    with pytest.raises(CgdbInputError, match="prior"):
        index.match(store[0, 0], 3, prior=-1)
    with pytest.raises(CgdbInputError, match="sizes"):
        CapIndex(store, np.zeros((5, 59), int))
    with pytest.raises(CgdbInputError, match="sizes"):
        CapIndex(store, cardinality(store).astype(float))
    with pytest.raises(CgdbInputError, match="same Ω"):
        CapIndex(store, cardinality(store) + 1)
    with pytest.raises(CgdbInputError, match="CapSets"):
        CapIndex(store[0])


def test_the_jaccard_prior_shrinks_small_bags_and_match_ranks_by_it():
    rng = np.random.default_rng(7)
    a = random_bags(rng, (50,), k=300, density=0.1)
    b = random_bags(rng, (50,), k=300, density=0.2)
    inter = (a & b).sum(axis=1)
    union = (a | b).sum(axis=1)
    np.testing.assert_allclose(jaccard(pack_bags(a), pack_bags(b), prior=20), 1 - inter / (union + 20), atol=1e-15)
    np.testing.assert_array_equal(jaccard(pack_bags(a), pack_bags(b), prior=0), jaccard(pack_bags(a), pack_bags(b)))
    # Two 3-word bags sharing 2 tie with two 300-word bags sharing 200 under eq. (3), not with a prior.
    small, big = np.zeros((2, 1500), bool), np.zeros((2, 1500), bool)
    small[0, [1, 2, 3]] = small[1, [2, 3, 4]] = True
    big[0, :300] = big[1, 100:400] = True
    (ds, db) = (jaccard(*pack_bags(x)) for x in (small, big))
    assert ds == db == 0.5
    assert jaccard(*pack_bags(small), prior=20) > jaccard(*pack_bags(big), prior=20)
    # match ranks a store by eq. (1) with the prior, and reports those distances.
    store = model_store(rng, 400, k=1500)
    query = pack_bags(random_bags(rng, (), k=1500, density=0.1))
    exact = capset_cap_distance(store, query, prior=20)
    order = np.lexsort((np.arange(len(store)), exact))
    result = match(query, store, 15, prior=20)
    np.testing.assert_array_equal(result.models, order[:15])
    np.testing.assert_array_equal(result.distances, exact[order[:15]])
    assert (capset_distance(store[:5], store[5:10], prior=20) >= capset_distance(store[:5], store[5:10])).all()
    with pytest.raises(CgdbInputError, match="prior"):
        match(query, store, 3, prior=-1)


def test_cap_refuses_view_indices_outside_the_views():
    rng = np.random.default_rng(13)
    packed = pack_bags(random_bags(rng, (60,), k=200, density=0.05))
    np.testing.assert_array_equal(cap(packed, VIEWS, 59, 0.0), packed[59])
    for v in (60, -1):
        with pytest.raises(CgdbInputError, match="does not exist"):
            cap(packed, VIEWS, v, 0.0)


def test_match_refuses_sizes_that_are_wrong_past_the_first_model():
    rng = np.random.default_rng(14)
    store = model_store(rng, 20)
    sizes = cardinality(store)
    wrong = sizes.copy()
    wrong[1:] = cardinality(model_store(rng, 19, omega=0.0))  # every model but the first: another Ω's caps
    with pytest.raises(CgdbInputError, match="same Ω"):
        match(store[0, 0], store, 3, sizes=wrong)
    np.testing.assert_array_equal(match(store[5, 5], store, 3, sizes=sizes).models,
                                  match(store[5, 5], store, 3).models)
