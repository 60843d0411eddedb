"""PSB retrieval statistics on distance matrices whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest

from cgdb_mj.retrieval import psb_statistics
from tests.psb_fixture import write_psb_layout


@pytest.fixture(scope="module")
def psb_root(tmp_path_factory):
    """14 primitives of 7 classes in the PSB layout: a labelled set every machine has."""
    return write_psb_layout(tmp_path_factory.mktemp("psb"), n_per_class=2)


def nearest_neighbour_bounds(distances: np.ndarray, labels) -> tuple[float, float]:
    """The nearest-neighbour score of a distance matrix computed directly (not by psb_statistics):
    its lowest and highest value over every way of breaking ties at the smallest distance."""
    labels = np.asarray(labels)
    lo = hi = 0.0
    queries = 0
    for i in range(len(labels)):
        if (labels == labels[i]).sum() < 2:
            continue
        others = np.delete(np.arange(len(labels)), i)
        d = distances[i, others]
        tied = others[d == d.min()]
        same = labels[tied] == labels[i]
        lo += same.all()
        hi += same.any()
        queries += 1
    return lo / queries, hi / queries


def test_a_perfect_descriptor_scores_one():
    labels = np.repeat(["a", "b", "c"], [3, 4, 5])
    d = (labels[:, None] != labels[None, :]).astype(float)
    s = psb_statistics(d, labels)
    assert s.nearest_neighbor == s.first_tier == s.second_tier == s.dcg == 1.0
    assert s.precision_at_first_recall == 1.0 and min(s.precision) == 1.0
    assert s.queries == 12 and s.classes == 3


def test_hand_computed_example():
    # Classes a a b b. Query 0 ranks 2, 1, 3 (relevant at rank 2); query 1 ranks 0 first.
    labels = np.array(["a", "a", "b", "b"])
    d = np.array([
        [0, 3, 1, 4],
        [1, 0, 5, 6],
        [5, 6, 0, 1],
        [5, 6, 1, 0],
    ], float)
    s = psb_statistics(d, labels)
    assert s.nearest_neighbor == pytest.approx(3 / 4)
    assert s.first_tier == pytest.approx(3 / 4)   # R = 1: the first result
    assert s.second_tier == pytest.approx(1.0)     # within the first 2
    # Query 0: relevant at rank 2 -> DCG = 1/log2(2) = 1; ideal = 1.
    assert s.dcg == pytest.approx(1.0)
    # Query 0's interpolated precision at every recall level is 1/2, the others 1.
    assert s.precision[0] == pytest.approx(((0.5 + 1) / 2 + 1) / 2)


def test_statistics_are_averaged_over_queries_and_over_classes():
    # Classes a a b b b; query 0 finds its class-mate only at rank 2, every other query at rank 1.
    labels = np.array(["a", "a", "b", "b", "b"])
    d = np.array([
        [0, 3, 1, 4, 5],
        [1, 0, 5, 6, 7],
        [5, 6, 0, 1, 2],
        [5, 6, 1, 0, 2],
        [5, 6, 2, 1, 0],
    ], float)
    s = psb_statistics(d, labels)
    assert s.nearest_neighbor == pytest.approx(4 / 5)
    assert s.nearest_neighbor_by_class == pytest.approx((1 / 2 + 1) / 2)
    assert s.precision_at_first_recall == pytest.approx((1 / 2 + 4) / 5) == s.precision[0]
    assert s.precision_at_first_recall_by_class == pytest.approx(((1 / 2 + 1) / 2 + 1) / 2) == s.precision_by_class[0]


def test_an_uninformative_descriptor_scores_the_chance_level():
    rng = np.random.default_rng(0)
    labels = np.repeat(np.arange(10), 10).astype(str)
    d = np.zeros((100, 100))  # every model at the same distance: ties are broken at random
    s = psb_statistics(d, labels)
    assert s.nearest_neighbor == pytest.approx(9 / 99, abs=0.06)
    d = rng.random((100, 100))
    assert psb_statistics(d, labels).first_tier == pytest.approx(9 / 99, abs=0.05)


def test_singleton_classes_are_not_queries_but_still_distractors():
    labels = np.array(["a", "a", "lonely"])
    d = np.array([[0, 2, 1], [2, 0, 1], [1, 1, 0]], float)
    s = psb_statistics(d, labels)
    assert s.queries == 2 and s.nearest_neighbor == 0.0


def test_capset_distance_matrices_are_eq2_for_every_prior():
    from cgdb_mj.descriptors import capset_distance, pack_bags
    from cgdb_mj.retrieval import capset_distance_matrices

    rng = np.random.default_rng(3)
    capsets = pack_bags(rng.random((11, 5, 300)) < 0.08)
    capsets[4, 2] = 0  # an empty cap
    plain, shrunk = capset_distance_matrices(capsets, 300, (0.0, 40.0), block=4)
    for prior, got in [(0.0, plain), (40.0, shrunk)]:
        expected = capset_distance(capsets[:, None], capsets[None, :], prior)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(np.diag(plain), 0.0)
    assert (shrunk >= plain).all()


def test_the_benchmark_cli_ranks_capsets_ahead_of_the_baselines_and_reuses_its_codebook(tmp_path, psb_root):
    import json
    import subprocess
    import sys

    base = [sys.executable, "-m", "cgdb_mj.retrieval", "--psb", str(psb_root), "--split", "train",
            "--method", "kmeans", "--words", "60", "--workers", "2"]
    first = tmp_path / "first"
    run = subprocess.run(base + ["--out", str(first)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-2000:]
    report = json.loads((first / "retrieval.json").read_text())
    assert report["models"] == 14 and report["codebook"]["descriptor"] == "rootsift"
    names = [d["descriptor"] for d in report["descriptors"]]
    assert len(names) == 12 and "CapSet_1pi" in names and "CapSet_1pi_prior40" in names
    assert names[-2].startswith("Zernike") and names[-1] == "D2"
    for d in report["descriptors"]:
        assert 0.0 <= d["nearest_neighbor"] <= 1.0 and len(d["precision"]) == len(d["precision_by_class"]) == 20
        # Each descriptor's distances are kept, between the report's models in its order.
        distances = np.load(first / "distances" / f"{d['descriptor']}.npy")
        assert distances.shape == (14, 14) and len(report["model_names"]) == 14
        lo, hi = nearest_neighbour_bounds(distances, report["labels"])
        assert lo - 1e-9 <= d["nearest_neighbor"] <= hi + 1e-9, (d["descriptor"], lo, hi)
    assert (first / "retrieval.png").stat().st_size > 0
    # Retrieval quality: on 7 classes of 2 primitives (chance 1 in 13), CapSets of half or all of the
    # sphere find the query's class-mate first more often than D2 or 3D Zernike (measured NN 1.0
    # against D2 0.71 and Zernike 0.86; one query is 0.07).
    nn = {d["descriptor"]: d["nearest_neighbor"] for d in report["descriptors"]}
    for capset in ("CapSet_2pi", "CapSet_4pi"):
        assert nn[capset] >= 0.9, nn
        assert nn[capset] >= nn["D2"] + 0.2 and nn[capset] >= nn["Zernike3D_order20"] + 0.1, nn
    # A second run given the first run's codebook scores every descriptor the same.
    again = tmp_path / "again"
    # --words differs: only the given codebook can give the first run's words.
    cmd = base + ["--out", str(again), "--codebook", str(first / "codebook.npz"), "--words", "20"]
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    second = json.loads((again / "retrieval.json").read_text())
    assert second["codebook"]["words"] == report["codebook"]["words"] and second["codebook"]["given"]
    assert [d["nearest_neighbor"] for d in second["descriptors"]] == [d["nearest_neighbor"] for d in report["descriptors"]]
    bad = subprocess.run(base + ["--out", str(again), "--codebook", str(tmp_path / "none.npz")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "does not exist" in bad.stderr


def test_the_benchmark_takes_other_solid_angles_and_refuses_impossible_ones(tmp_path, psb_root):
    import subprocess
    import sys

    from cgdb_mj import retrieval

    report = retrieval.run(str(psb_root), "train", str(tmp_path / "run"), n_words=40, method="kmeans", workers=1,
                           limit=12, prior=0.0, omegas=(0.0, 1.09 * np.pi))
    assert [d["descriptor"] for d in report["descriptors"]] == ["CapSet_0pi", "CapSet_1.09pi", "Zernike3D_order20", "D2"]
    assert report["descriptors"][1]["omega"] == pytest.approx(1.09 * np.pi)
    bad = subprocess.run([sys.executable, "-m", "cgdb_mj.retrieval", "--psb", str(psb_root), "--out", str(tmp_path / "bad"),
                          "--omegas", "0", "5"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "solid angle" in bad.stderr and not (tmp_path / "bad").exists()


def test_the_benchmark_runs_on_a_dask_cluster_as_on_local_processes(tmp_path, monkeypatch, psb_root):
    distributed = pytest.importorskip("distributed")
    from cgdb_mj import retrieval

    kw = dict(n_words=30, method="kmeans", limit=4, prior=0.0, omegas=(0.0, np.pi))
    local = retrieval.run(str(psb_root), "train", str(tmp_path / "local"), workers=1, **kw)
    # An empty cache for the cluster's workers: they render and describe every model themselves.
    monkeypatch.setenv("CGDB_MJ_CACHE", str(tmp_path / "cache"))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        dask = retrieval.run(str(psb_root), "train", str(tmp_path / "dask"), scheduler=cluster.scheduler_address, **kw)
    assert dask["model_names"] == local["model_names"]
    for name in [d["descriptor"] for d in local["descriptors"]]:
        assert np.array_equal(np.load(tmp_path / "dask" / "distances" / f"{name}.npy"),
                              np.load(tmp_path / "local" / "distances" / f"{name}.npy"))


def test_a_killed_benchmark_resumes_after_the_solid_angles_it_finished(tmp_path, monkeypatch, psb_root):
    from cgdb_mj import retrieval

    kw = dict(n_words=40, method="kmeans", workers=1, limit=12)
    clean = retrieval.run(str(psb_root), "train", str(tmp_path / "clean"), **kw)
    statistics, distance_matrices = retrieval.psb_statistics, retrieval.capset_distance_matrices
    calls = []

    def killed_at_the_fifth(*args, **kwargs):
        calls.append(1)
        if len(calls) == 5:  # Ω = 0 and π/3 are done, each with and without the prior
            raise KeyboardInterrupt
        return statistics(*args, **kwargs)

    monkeypatch.setattr(retrieval, "psb_statistics", killed_at_the_fifth)
    with pytest.raises(KeyboardInterrupt):
        retrieval.run(str(psb_root), "train", str(tmp_path / "killed"), **kw)
    partial = tmp_path / "killed" / "retrieval.partial.jsonl"
    assert len(partial.read_text().splitlines()) == 4
    # A finished Ω whose matrix is gone is matched again; another run's matrix is cleared away.
    distances = tmp_path / "killed" / "distances"
    (distances / "CapSet_0.333pi_prior40.npy").unlink()
    (distances / "CapSet_1pi_prior20.npy").write_bytes(b"another run's")
    matched = []
    monkeypatch.setattr(retrieval, "psb_statistics", statistics)
    monkeypatch.setattr(retrieval, "capset_distance_matrices",
                        lambda *args, **kwargs: matched.append(1) or distance_matrices(*args, **kwargs))
    resumed = retrieval.run(str(psb_root), "train", str(tmp_path / "killed"), **kw)
    assert len(matched) == 4  # only π/3, π, 2π and 4π are matched again
    assert sorted(p.name for p in distances.iterdir()) == sorted(f"{d['descriptor']}.npy" for d in clean["descriptors"])
    for got, expected in zip(resumed["descriptors"], clean["descriptors"], strict=True):
        assert got["descriptor"] == expected["descriptor"]
        assert (got["nearest_neighbor"], got["dcg"], list(got["precision"])) == (
            expected["nearest_neighbor"], expected["dcg"], list(expected["precision"]))
    assert not partial.exists()


def test_resuming_keeps_only_this_runs_whole_lines(tmp_path):
    import json

    from cgdb_mj.retrieval import _finished_descriptors

    partial = tmp_path / "retrieval.partial.jsonl"
    mine = json.dumps({"key": "K", "entry": {"descriptor": "CapSet_0pi", "nearest_neighbor": 0.5}})
    other = json.dumps({"key": "L", "entry": {"descriptor": "CapSet_1pi", "nearest_neighbor": 0.7}})
    partial.write_text(f"{mine}\n{other}\n" + '{"key": "K", "ent')  # the last line cut short by a kill
    assert _finished_descriptors(partial, "K") == {"CapSet_0pi": {"descriptor": "CapSet_0pi", "nearest_neighbor": 0.5}}
    assert partial.read_text() == mine + "\n"  # the next append starts a line of its own


def test_statistics_refuse_what_they_cannot_rank():
    from cgdb_mj.errors import CgdbInputError

    d = [[0.0, 1.0, 2.0], [1.0, 0.0, 1.5], [2.0, 1.5, 0.0]]
    assert psb_statistics(d, ["a", "a", "b"]).nearest_neighbor == 1.0  # a nested list is a matrix too
    bad = np.array(d)
    bad[0, 2] = np.nan
    with pytest.raises(CgdbInputError, match="non-finite"):
        psb_statistics(bad, ["a", "a", "b"])
    with pytest.raises(CgdbInputError, match="no query"):
        psb_statistics(d, ["a", "b", "c"])
    with pytest.raises(CgdbInputError, match=r"\(3, 3\)"):
        psb_statistics(np.zeros((3, 3)), ["a", "a"])


def test_the_benchmark_refuses_solid_angles_it_would_report_under_one_name_and_an_empty_limit(tmp_path):
    from cgdb_mj import retrieval
    from cgdb_mj.errors import CgdbInputError
    from cgdb_mj.views import viewpoints

    # Caps of 10 views and of 12 (a ring of views 0.6514π away), both CapSet_0.651pi at 3 significant digits.
    ring = 2 * np.pi * (1 - np.sort(viewpoints() @ viewpoints()[0])[-11])
    with pytest.raises(CgdbInputError, match="both be reported as CapSet_0.651pi"):
        retrieval.run(str(tmp_path), "train", str(tmp_path / "out"), omegas=(ring * (1 - 1e-4), ring))
    with pytest.raises(CgdbInputError, match=r"limit \(--limit\)=0"):
        retrieval.run(str(tmp_path), "train", str(tmp_path / "out"), limit=0)
    assert not (tmp_path / "out").exists()


def test_the_options_are_checked_once_and_say_which_capsets_are_reported():
    from cgdb_mj.errors import CgdbInputError
    from cgdb_mj.retrieval import RetrievalOptions, capset_omegas

    assert RetrievalOptions().priors == (0.0, 40.0) and RetrievalOptions(prior=0).priors == (0.0,)
    for bad, match in (({"method": "spectral"}, "method='spectral'"), ({"descriptor": "orb"}, "descriptor='orb'"),
                       ({"n_words": 0}, "n_words"), ({"codebook_features": -5}, "codebook_features"),
                       ({"prior": -1.0}, "prior")):
        with pytest.raises(CgdbInputError, match=match):
            RetrievalOptions(**bad)
    # The paper's five solid angles, each reported under eq. (3)'s name and the prior's.
    named = capset_omegas(RetrievalOptions())
    assert [round(o / np.pi, 3) for o, _ in named] == [0.0, 0.333, 1.0, 2.0, 4.0]
    assert [names for _, names in named][2] == ["CapSet_1pi", "CapSet_1pi_prior40"]
    assert [names for _, names in capset_omegas(RetrievalOptions(prior=0))][2] == ["CapSet_1pi"]


def test_a_split_whose_models_all_fail_is_refused_with_their_errors(tmp_path):
    from cgdb_mj import retrieval
    from cgdb_mj.errors import CgdbInputError

    cla = tmp_path / "benchmark" / "classification" / "v1" / "base" / "train.cla"
    cla.parent.mkdir(parents=True)
    cla.write_text("PSB 1\n1 2\n\nthing 0 2\n1\n2\n")
    for i in (1, 2):
        off = tmp_path / "benchmark" / "db" / "0" / f"m{i}" / f"m{i}.off"
        off.parent.mkdir(parents=True)
        off.write_text("OFF\n0 0 0\n")  # no vertices, no faces
    with pytest.raises(CgdbInputError, match="0 of 2 models could be described, and retrieval needs two; m1: .*; m2: "):
        retrieval.run(str(tmp_path), "train", str(tmp_path / "out"), workers=1, method="kmeans")


def test_the_codebook_follows_the_builds_rule_unless_asked():
    from cgdb_mj.build import LARGE_STORE
    from cgdb_mj.retrieval import codebook_choice

    assert codebook_choice(644, None, None) == (8000, "kmeans")  # a PSB split, as a store of it
    assert codebook_choice(LARGE_STORE - 1, None, None) == (1500, "affinity_propagation")
    assert codebook_choice(644, 1500, "affinity_propagation") == (1500, "affinity_propagation")
    assert codebook_choice(40, 3000, None) == (3000, "affinity_propagation")


def test_hand_computed_tiers_dcg_and_interpolated_precision_over_queries_and_classes():
    # Classes a a a b b; each row's ranking of the others (relevant: same class).
    labels = np.array(["a", "a", "a", "b", "b"])
    rankings = {0: [3, 1, 2, 4],  # hits at ranks 2, 3
                1: [0, 3, 2, 4],  # ranks 1, 3
                2: [0, 1, 3, 4],  # ranks 1, 2
                3: [4, 0, 1, 2],  # rank 1
                4: [0, 1, 3, 2]}  # rank 3
    d = np.zeros((5, 5))
    for q, order in rankings.items():
        d[q, order] = np.arange(1, 5)
    s = psb_statistics(d, labels)
    g = 1 / np.log2(3)  # DCG's discount at rank 3
    per_query = {"first_tier": [1 / 2, 1 / 2, 1, 1, 0], "second_tier": [1, 1, 1, 1, 0],
                 "dcg": [(1 + g) / 2, (1 + g) / 2, 1, 1, g]}
    for name, values in per_query.items():
        assert getattr(s, name) == pytest.approx(np.mean(values)), name
        assert getattr(s, f"{name}_by_class") == pytest.approx((np.mean(values[:3]) + np.mean(values[3:])) / 2), name
    # Interpolated precision (the best at that recall or beyond): query 1 reaches recall 1/2 at
    # rank 1 (precision 1) and recall 1 at rank 3 (2/3); query 0 has 2/3 throughout, query 4 1/3.
    upto_half = [2 / 3, 1, 1, 1, 1 / 3]
    beyond = [2 / 3, 2 / 3, 1, 1, 1 / 3]
    expected = [np.mean(upto_half)] * 10 + [np.mean(beyond)] * 10
    np.testing.assert_allclose(s.precision, expected, rtol=1e-12)
    by_class = [(np.mean(upto_half[:3]) + np.mean(upto_half[3:])) / 2] * 10 + \
               [(np.mean(beyond[:3]) + np.mean(beyond[3:])) / 2] * 10
    np.testing.assert_allclose(s.precision_by_class, by_class, rtol=1e-12)
    assert s.recall[9] == 0.5 and s.recall[-1] == 1.0


def test_ties_are_broken_by_a_seeded_shuffle_not_by_the_input_order():
    from cgdb_mj.retrieval import rank_order

    tied = np.zeros((40, 40))
    order = rank_order(tied)
    assert order.shape == (40, 39)
    rows = order.tolist()
    assert all(sorted(row) == [j for j in range(40) if j != q] for q, row in enumerate(rows))
    # One seeded shuffle of the models ranks every query's ties, and it is not the input order.
    assert all([j for j in rows[q] if j != r] == [j for j in rows[r] if j != q] for q in range(40) for r in range(q))
    assert all(row != sorted(row) for row in rows)
    np.testing.assert_array_equal(rank_order(tied, seed=0), order)
    assert not np.array_equal(rank_order(tied, seed=1), order)
