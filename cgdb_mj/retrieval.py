"""Retrieval statistics of the Princeton Shape Benchmark, from a distance matrix and class labels.

Leave-one-out: every model with at least one other member of its class present is a query
against all the other models. With ``R`` = class size − 1 relevant models per query (Shilane et
al. 2004, the PSB's psbTable):

- nearest neighbour: the share of queries whose closest model is in their class;
- first tier / second tier: the share of the R relevant models among the first R / 2R retrieved;
- DCG: discounted cumulative gain (gain 1 for a relevant model at rank i, discounted by
  1/log2(i) from rank 2 on), divided by the ideal DCG;
- precision/recall: each query's precision at recall levels 0.05, 0.10, …, 1.0, interpolated
  (the highest precision at that recall or beyond).

Every statistic and the PR curve are given averaged over queries ("micro", psbTable's default)
and averaged within each class, then over classes ("macro", ``*_by_class``). The paper's own
operating point is the interpolated precision at the first recall level. The paper says its
Fig. 2 curves are "averaged over the test classes", which reads either way; the issue's reference
table of simple descriptors on the same split is the micro average: on the PSB train split the
benchmark's own D2 comes within 0.03 of that table's NN, first tier and DCG (0.345 / 0.202 / 0.483
against 0.370 / 0.214 / 0.494), and its P@1st is 0.481 averaged over queries (0.035 under the
table's 0.516, as its NN is 0.025 under) but 0.399 averaged over classes
(``benchmarks/results/psb_train``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from cgdb_mj.descriptors import PAPER_OMEGAS, pack_bags

if TYPE_CHECKING:
    from cgdb_mj.codebook import Codebook
    from cgdb_mj.collections import ModelSpec
    from cgdb_mj.features import SiftParams
    from cgdb_mj.views import ViewParams

RECALL_LEVELS = np.arange(1, 21) / 20.0
# Bump when zernike_descriptor or d2_histogram change what they give for the same mesh (cache key).
_BASELINES_VERSION = 1


@dataclass(frozen=True)
class RetrievalStats:
    """PSB statistics of one descriptor, averaged over queries and (``*_by_class``) over classes;
    ``precision`` and ``precision_by_class`` are the PR curves at ``recall`` (20 levels), their
    first values the precision at the first recall level."""

    nearest_neighbor: float
    first_tier: float
    second_tier: float
    dcg: float
    nearest_neighbor_by_class: float
    first_tier_by_class: float
    second_tier_by_class: float
    dcg_by_class: float
    precision_at_first_recall: float
    precision_at_first_recall_by_class: float
    recall: tuple[float, ...]
    precision: tuple[float, ...]
    precision_by_class: tuple[float, ...]
    queries: int
    classes: int

    def to_dict(self) -> dict:
        return asdict(self)


def rank_order(distances: np.ndarray, seed: int = 0) -> np.ndarray:
    """(n, n-1) indices of the other models by increasing distance for every query (row), the
    query itself left out; ties broken by a seeded random permutation, so that a descriptor
    that cannot tell models apart is not credited with the input order."""
    return _rank_order(_check_distances(distances), seed)


def _rank_order(d: np.ndarray, seed: int) -> np.ndarray:
    """`rank_order` of distances already checked by `_check_distances`."""
    n = len(d)
    perm = np.random.default_rng(seed).permutation(n)
    d = d[:, perm]
    d[np.arange(n), np.argsort(perm)] = np.inf
    order = np.argsort(d, axis=1, kind="stable")[:, : n - 1]
    return perm[order]


def _check_distances(distances: np.ndarray) -> np.ndarray:
    """``distances`` as a float (n, n) array, or CgdbInputError unless square, n >= 2, and finite
    (the query's own distance is set to inf to leave it out of its ranking)."""
    from cgdb_mj.errors import CgdbInputError

    d = np.array(distances, dtype=float)
    if d.ndim != 2 or d.shape[0] != d.shape[1] or len(d) < 2:
        raise CgdbInputError(f"distances must be a square (n, n) matrix with n >= 2, got shape {d.shape}")
    if not np.isfinite(d).all():
        raise CgdbInputError(f"distances hold {int((~np.isfinite(d)).sum())} non-finite values")
    return d


def psb_statistics(distances: np.ndarray, labels: list[str] | np.ndarray, seed: int = 0) -> RetrievalStats:
    """The PSB statistics of a (n, n) distance matrix between models with class ``labels`` (n,)."""
    from cgdb_mj.errors import CgdbInputError

    labels = np.asarray(labels)
    n = len(labels)
    distances = _check_distances(distances)
    if distances.shape != (n, n):
        raise CgdbInputError(f"distances must be ({n}, {n}) for {n} labels, got {distances.shape}")
    _, cls, counts = np.unique(labels, return_inverse=True, return_counts=True)
    relevant_count = counts[cls] - 1
    queries = np.flatnonzero(relevant_count > 0)
    if len(queries) == 0:
        raise CgdbInputError(f"no query: none of the {n} models has another model of its class")
    order = _rank_order(distances, seed)[queries]
    hit = cls[order] == cls[queries][:, None]  # (q, n-1)
    R = relevant_count[queries]
    ranks = np.arange(1, n)

    nn = hit[:, 0].astype(float)
    cum = np.cumsum(hit, axis=1)
    ft = cum[np.arange(len(queries)), np.minimum(R, n - 1) - 1] / R
    st = cum[np.arange(len(queries)), np.minimum(2 * R, n - 1) - 1] / R
    discount = np.ones(n - 1)
    discount[1:] = 1.0 / np.log2(ranks[1:])
    dcg = (hit * discount).sum(axis=1)
    ideal = np.cumsum(discount)[R - 1]
    dcg = dcg / ideal

    precision = cum / ranks
    recall = cum / R[:, None]
    # Interpolated precision at each recall level: the best precision at that recall or beyond.
    interp = np.empty((len(queries), len(RECALL_LEVELS)))
    best_beyond = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]
    for j, level in enumerate(RECALL_LEVELS):
        reached = recall >= level - 1e-12
        first = reached.argmax(axis=1)
        interp[:, j] = best_beyond[np.arange(len(queries)), first]

    qcls = cls[queries]
    classes = np.unique(qcls)

    def by_class(x: np.ndarray) -> np.ndarray:
        return np.array([x[qcls == c].mean(axis=0) for c in classes])

    curve = interp.mean(axis=0)
    class_curve = by_class(interp).mean(axis=0)
    return RetrievalStats(
        nearest_neighbor=float(nn.mean()),
        first_tier=float(ft.mean()),
        second_tier=float(st.mean()),
        dcg=float(dcg.mean()),
        nearest_neighbor_by_class=float(by_class(nn).mean()),
        first_tier_by_class=float(by_class(ft).mean()),
        second_tier_by_class=float(by_class(st).mean()),
        dcg_by_class=float(by_class(dcg).mean()),
        precision_at_first_recall=float(curve[0]),
        precision_at_first_recall_by_class=float(class_curve[0]),
        recall=tuple(float(r) for r in RECALL_LEVELS),
        precision=tuple(float(p) for p in curve),
        precision_by_class=tuple(float(p) for p in class_curve),
        queries=len(queries),
        classes=len(classes),
    )


# ---------------------------------------------------------------------------------------------
# The retrieval benchmark: python -m cgdb_mj.retrieval


def model_descriptors(spec: ModelSpec, views: ViewParams, sift: SiftParams, zernike_grid: int = 64) -> dict:
    """What retrieval needs of one PSB model (runs in a worker): SIFT features of its 60 views and
    of its 6 bounding-box-face views (uint8, CSR), its 3D Zernike invariants and its D2 histogram
    (all cached on disk, keyed by the repaired mesh's content), or its name and the error that
    stopped it.

    Views need the model at the database's geometry (repaired, unit scale), looking at a centre of
    mass; a benchmark over a split it has never seen cannot wait for coacd, so the centre of mass
    and max radius are those of the mesh's convex hull taken as a solid (the store's objects,
    when a store is given, use their coacd parts instead).
    """
    import trimesh

    from cgdb_mj import cache
    from cgdb_mj.errors import CgdbInputError
    from cgdb_mj.features import object_features
    from cgdb_mj.objects import ObjectModel, repair_mesh
    from cgdb_mj.scales import unit_scale
    from cgdb_mj.shape_distribution import d2_histogram
    from cgdb_mj.views import face_directions
    from cgdb_mj.zernike import zernike_descriptor

    try:
        mesh, _ = repair_mesh(spec.load_mesh(), spec.name)
        mesh.apply_scale(unit_scale(mesh, spec.metric))
        hull = trimesh.convex.convex_hull(mesh.vertices)
        obj = ObjectModel.from_parts(mesh, ((hull.vertices, hull.faces),), spec.name)
        desc, off = object_features(obj, views, sift)
        fdesc, foff = object_features(obj, views, sift, directions=face_directions(mesh))
        key = cache.content_key(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64),
                                zernike_grid, _BASELINES_VERSION)
        baselines = cache.load_arrays("baselines", key)
        if baselines is None:
            # As long as the views to compute (0.5 s per model at grid 64): a resumed run reads them.
            baselines = {"zernike": zernike_descriptor(mesh, grid=zernike_grid), "d2": d2_histogram(mesh)}
            cache.store_arrays("baselines", key, baselines)
    except CgdbInputError as exc:
        return {"name": spec.name, "error": str(exc)}
    return {"name": spec.name, "descriptors": np.asarray(desc, np.uint8), "offsets": np.asarray(off),
            "face_descriptors": np.asarray(fdesc, np.uint8), "face_offsets": np.asarray(foff),
            "zernike": baselines["zernike"], "d2": baselines["d2"]}


def capset_distance_matrices(capsets: np.ndarray, n_words: int, priors: tuple[float, ...] = (0.0,),
                             block: int = 8) -> list[np.ndarray]:
    """(N, N) eq. (2) distances between the CapSets (N, C, w) uint64 of N models, one matrix per
    Jaccard prior (``descriptors.jaccard``): the minimum distance over all pairs of their caps.
    Intersections come from one float32 matrix product per block of models (exact: counts stay
    far below 2^24), shared by every prior."""
    from cgdb_mj.descriptors import jaccard_from_counts, unpack_bags

    n, c, _ = capsets.shape
    x = unpack_bags(capsets, n_words).astype(np.float32).reshape(n * c, n_words)
    size = x.sum(axis=1)
    out = [np.empty((n, n)) for _ in priors]
    for i in range(0, n, block):
        rows = slice(i * c, min(n, i + block) * c)
        inter = x[rows] @ x.T
        union = size[rows, None] + size[None, :] - inter
        for d, prior in zip(out, priors):
            d[i : i + block] = jaccard_from_counts(inter, union, prior).reshape(-1, c, n, c).min(axis=(1, 3))
    return out


def load_codebook(path: str) -> Codebook:
    """The codebook of a cgdb_mj store (a directory) or of an .npz written by ``Codebook.save``
    (as every benchmark run writes ``DIR/codebook.npz``, so a test split can reuse a train codebook)."""
    from pathlib import Path

    from cgdb_mj.codebook import Codebook
    from cgdb_mj.database import Database

    return Database(path).codebook() if Path(path).is_dir() else Codebook.load(path)


DEFAULT_PRIOR = 40.0
"""The Jaccard prior (words) the benchmark reports beside eq. (3)'s (``descriptors`` docstring)."""


# Bump when the statistics or the distance matrices change for the same bags: a killed run's
# partial results are then computed anew.
_STATISTICS_VERSION = 2


def codebook_choice(n_models: int, n_words: int | None, method: str | None) -> tuple[int, str]:
    """The codebook (words, method) for ``n_models`` models: what was asked, else the build's rule
    (`build.default_codebook`: the paper's 1500 affinity-propagation words, 8000 k-means words
    from 300 models on), so that a split is described as a store of it would be."""
    from cgdb_mj.build import default_codebook

    words, default_method = default_codebook(n_models)
    return (words if n_words is None else n_words), (method or default_method)


@dataclass(frozen=True)
class RetrievalOptions:
    """The benchmark's settings, validated once and kept in its report. ``n_words`` and
    ``method`` (affinity_propagation or kmeans) of the codebook (None: the build's rule for the
    split's size, `codebook_choice`), clustering ``codebook_features`` (None: all) SIFT
    ``descriptor`` s (rootsift or sift), or the codebook at ``codebook_path``; ``limit``: the
    split's first models only; ``seed`` of the codebook's subsample and the ranking's ties;
    ``prior``: the Jaccard prior of the second CapSet distance (0: eq. (3) only); ``omegas``:
    the nominal solid angles of the CapSets (sr; the paper's five)."""

    n_words: int | None = None
    method: str | None = None
    descriptor: str = "rootsift"
    codebook_path: str | None = None
    limit: int | None = None
    seed: int = 0
    codebook_features: int | None = None
    prior: float = DEFAULT_PRIOR
    omegas: tuple[float, ...] = PAPER_OMEGAS

    def __post_init__(self) -> None:
        from cgdb_mj.descriptors import check_prior
        from cgdb_mj.errors import CgdbInputError

        for what, value in (("n_words (--words)", self.n_words), ("limit (--limit)", self.limit),
                            ("codebook_features (--codebook-features)", self.codebook_features)):
            if value is not None:
                _check_count(what, value)
        if self.method not in (None, "affinity_propagation", "kmeans") or self.descriptor not in ("rootsift", "sift"):
            raise CgdbInputError(f"method={self.method!r} / descriptor={self.descriptor!r}: use affinity_propagation "
                                 "or kmeans, rootsift or sift")
        object.__setattr__(self, "prior", check_prior(self.prior))
        object.__setattr__(self, "omegas", tuple(self.omegas))

    @property
    def priors(self) -> tuple[float, ...]:
        """The CapSet distances' priors: eq. (3)'s 0, and ``prior`` when it is not 0."""
        return (0.0, self.prior) if self.prior else (0.0,)


def run(psb_root: str, split: str, out: str, options: RetrievalOptions | None = None, *, workers: int = 2,
        scheduler: str | None = None, **settings) -> dict:
    """The paper's Fig. 2 on a PSB split: CapSet_Ω at the ``options.omegas`` (made
    distinguishable by ``descriptors.distinguishable_omegas``), each with eq. (3)'s Jaccard
    distance and with the Jaccard prior, and the baselines 3D Zernike and D2, leave-one-out.
    ``options``: a `RetrievalOptions` (the defaults when None), ``settings`` override its fields.
    Writes ``out/retrieval.json``, ``out/retrieval.png`` (eq. (3)'s curves and the baselines'),
    every descriptor's distance matrix (``out/distances/NAME.npy``, rows and columns in the
    report's ``model_names`` order) and the codebook, ``out/codebook.npz``; returns the JSON's
    content. A killed run resumes: the models' features, their baselines and the codebook come
    back from the on-disk cache (the codebook's "seconds" are then the read's), and each Ω's
    statistics from ``out/retrieval.partial.jsonl``, written as they come (removed once the
    report is written). The models' views, features and baselines are computed by ``workers``
    local processes, or by the Dask distributed cluster at ``scheduler`` (``parallel.executor``)."""
    import json
    import time
    from pathlib import Path

    from cgdb_mj.cli import own_out_dir
    from cgdb_mj.features import SiftParams
    from cgdb_mj.views import ViewParams

    t0 = time.perf_counter()
    options = RetrievalOptions(**settings) if options is None else replace(options, **settings)
    # Checked before the views are made: a bad setting should not cost the whole run.
    omegas = capset_omegas(options)
    if not scheduler:
        _check_count("workers (--workers)", workers)
    out_dir = own_out_dir(Path(out), "retrieval")  # made only once every setting is known to be sound
    views, sift = ViewParams(), SiftParams()
    coll, results, failed = describe_split(psb_root, split, options.limit, views, sift, workers, scheduler)
    labels = [coll[r["name"]].labels[0] for r in results]
    t_views = time.perf_counter() - t0
    t = time.perf_counter()
    codebook = split_codebook(results, options, len(coll.models))
    t_codebook = time.perf_counter() - t
    bags = np.stack([pack_bags(codebook.bags(r["descriptors"].astype(np.float32), r["offsets"])) for r in results])
    descriptors = capset_statistics(bags, labels, omegas, codebook.n_words, options, out_dir)
    descriptors += baseline_statistics(results, labels, options.seed, out_dir)
    report = {
        "split": split, "psb": str(psb_root), "models": len(results), "missing_on_disk": len(coll.missing),
        "failed": failed, "codebook": {"words": codebook.n_words, "method": codebook.method,
                                       "descriptor": codebook.descriptor, "seconds": t_codebook,
                                       "given": options.codebook_path},
        "views": {"seconds": t_views, "features_per_view": float(np.mean([len(r["descriptors"]) / 60 for r in results]))},
        "config": {"views": views.__dict__, "sift": sift.__dict__, "seed": options.seed},
        "descriptors": descriptors,
        "model_names": [r["name"] for r in results], "labels": labels,
    }
    codebook.save(out_dir / "codebook.npz")
    (out_dir / "retrieval.json").write_text(json.dumps(report, indent=1, default=float))
    (out_dir / "retrieval.partial.jsonl").unlink(missing_ok=True)
    _keep_only_distances(out_dir, {d["descriptor"] for d in descriptors})
    from cgdb_mj.plots import plot_precision_recall

    plot_precision_recall([d for d in descriptors if not d["prior"]], out_dir / "retrieval.png",
                          title=f"PSB {split}: {len(results)} models")
    return report


def capset_omegas(options: RetrievalOptions) -> list[tuple[float, list[str]]]:
    """Each CapSet's solid angle (sr, made distinguishable on the store's viewpoints) with the
    names its distances are reported under (one per prior); two solid angles that would be
    reported under one name are a CgdbInputError."""
    from cgdb_mj.descriptors import distinguishable_omegas
    from cgdb_mj.errors import CgdbInputError
    from cgdb_mj.views import viewpoints

    out, named = [], {}
    for omega in distinguishable_omegas(viewpoints(), options.omegas):
        names = _capset_names(omega, options.priors)
        other = named.setdefault(names[0], omega)
        if other != omega:
            raise CgdbInputError(f"solid angles {other / np.pi:.6g}π and {omega / np.pi:.6g}π would both be "
                                 f"reported as {names[0]}: give solid angles further apart")
        out.append((omega, names))
    return out


def describe_split(psb_root: str, split: str, limit: int | None, views: ViewParams, sift: SiftParams, workers: int,
                   scheduler: str | None):
    """The split's models (its first ``limit``) rendered and described (`model_descriptors`) by
    ``workers`` processes or the cluster at ``scheduler``: (the collection, the descriptions of
    those that worked, {name: why} of those that did not). Fewer than two described is a
    CgdbInputError."""
    from tqdm import tqdm

    from cgdb_mj.collections import Collection, psb
    from cgdb_mj.errors import CgdbInputError
    from cgdb_mj.parallel import executor

    # Before the PSB is read, so that an unreachable or malformed --scheduler is the first error.
    submit, as_completed, close = executor(workers, scheduler)
    try:
        coll = psb(psb_root, split)
        if limit is not None:
            coll = Collection(coll.name, coll.models[:limit], coll.missing)
        futures = {submit(model_descriptors, spec, views, sift): i for i, spec in enumerate(coll)}
        results = [None] * len(coll)
        for fut in tqdm(as_completed(futures), total=len(futures), desc="views", unit="model"):
            i = futures[fut]
            try:
                results[i] = fut.result()
            except Exception as exc:  # one model's unexpected failure is recorded, as the build does
                results[i] = {"name": coll[i].name, "error": f"{type(exc).__name__}: {exc}"}
    finally:
        close()
    failed = {r["name"]: r["error"] for r in results if "error" in r}
    results = [r for r in results if "error" not in r]
    if len(results) < 2:
        raise CgdbInputError(f"{len(results)} of {len(coll)} models could be described, and retrieval needs two"
                             + "".join(f"; {k}: {v}" for k, v in list(failed.items())[:3]))
    return coll, results, failed


def split_codebook(results: list[dict], options: RetrievalOptions, n_models: int) -> Codebook:
    """The codebook the split's views are encoded with: ``options.codebook_path``'s, or one
    clustered from the models' face descriptors (``codebook_features`` of them, a seeded
    subsample, when set) with ``codebook_choice``'s words and method for ``n_models``."""
    from cgdb_mj.codebook import build_codebook

    if options.codebook_path:
        return load_codebook(options.codebook_path)
    n_words, method = codebook_choice(n_models, options.n_words, options.method)
    faces = np.concatenate([r["face_descriptors"] for r in results]).astype(np.float32)
    if options.codebook_features and options.codebook_features < len(faces):
        # A seeded subsample: affinity propagation's kNN graph and messages grow with n^2 and n*500.
        faces = faces[np.sort(np.random.default_rng(options.seed).choice(len(faces), options.codebook_features,
                                                                         replace=False))]
    return build_codebook(faces, min(n_words, len(faces) // 4), method=method, seed=options.seed,
                          descriptor=options.descriptor)


def capset_statistics(bags: np.ndarray, labels: list[str], omegas: list[tuple[float, list[str]]], n_words: int,
                      options: RetrievalOptions, out_dir) -> list[dict]:
    """Each CapSet_Ω's distance matrices (one per prior, saved in ``out_dir``) and their PSB
    statistics, one entry per name. Each Ω's entries are appended to
    ``out_dir/retrieval.partial.jsonl`` as they come, keyed by the run's content, so that a killed
    run takes them back instead of computing them again."""
    import json
    import time

    from tqdm import tqdm

    from cgdb_mj.cache import content_key
    from cgdb_mj.descriptors import caps
    from cgdb_mj.views import viewpoints

    directions = viewpoints()
    partial = out_dir / "retrieval.partial.jsonl"
    run_key = content_key(bags, np.array(labels), options.seed, options.priors, _STATISTICS_VERSION)
    done = _finished_descriptors(partial, run_key)
    descriptors = []
    for omega, names in tqdm(omegas, desc="CapSet_Ω", unit="Ω"):
        if all(name in done and done[name]["omega"] == float(omega) and _has_distances(out_dir, name, len(bags))
               for name in names):
            descriptors += [done[name] for name in names]
            continue
        t = time.perf_counter()
        capsets = np.stack([caps(b, directions, omega) for b in bags])
        if omega >= 4 * np.pi - 1e-9:
            capsets = capsets[:, :1]  # one cap holds the whole sphere
        matrices = capset_distance_matrices(capsets, n_words, options.priors)
        seconds = (time.perf_counter() - t) / len(options.priors)
        for name, p, distances in zip(names, options.priors, matrices):
            _save_distances(out_dir, name, distances)
            descriptors.append({"descriptor": name, "omega": float(omega), "prior": p, "seconds": seconds,
                                **psb_statistics(distances, labels, options.seed).to_dict()})
            with open(partial, "a") as f:
                f.write(json.dumps({"key": run_key, "entry": descriptors[-1]}, default=float) + "\n")
    return descriptors


def baseline_statistics(results: list[dict], labels: list[str], seed: int, out_dir) -> list[dict]:
    """The baselines' entries: 3D Zernike (order 20) and D2 (L1) distance matrices of the models'
    descriptions (saved in ``out_dir``) and their PSB statistics."""
    import time

    from scipy.spatial.distance import cdist

    from cgdb_mj.zernike import zernike_distances

    out = []
    for name, distance_fn, key in (("Zernike3D_order20", zernike_distances, "zernike"),
                                   ("D2", lambda h: cdist(h, h, "cityblock"), "d2")):
        t = time.perf_counter()
        distances = distance_fn(np.stack([r[key] for r in results]))
        seconds = time.perf_counter() - t
        _save_distances(out_dir, name, distances)
        out.append({"descriptor": name, "omega": None, "prior": None, "seconds": seconds,
                    **psb_statistics(distances, labels, seed).to_dict()})
    return out


OUT_MARKER = ".cgdb_mj-retrieval"  # what cli.own_out_dir marks this command's --out with
"""The file that marks a folder as written by ``python -m cgdb_mj.retrieval``: only such a folder
(or an empty or new one) is written into, and only its own files are ever replaced or removed."""


def _check_count(what: str, value) -> None:
    from cgdb_mj.errors import CgdbInputError

    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise CgdbInputError(f"{what}={value!r}: give a whole number >= 1")


def _ours(name: str) -> bool:
    """Whether a file name in ``distances/`` is one this command writes: a descriptor's matrix or
    the temporary file of one."""
    if name.startswith(".") and name.endswith(".partial"):
        name = name[1 : -len(".partial")] + ".npy"
    return name.endswith(".npy") and (name.startswith("CapSet_") or name in ("Zernike3D_order20.npy", "D2.npy"))


def _capset_names(omega: float, priors: tuple[float, ...]) -> list[str]:
    """The report's names of CapSet_Ω scored with each prior, e.g. CapSet_1pi, CapSet_1pi_prior40."""
    return [f"CapSet_{omega / np.pi:.3g}pi" + (f"_prior{p:g}" if p else "") for p in priors]


def _save_distances(out_dir, name: str, distances: np.ndarray) -> None:
    """``out_dir/distances/NAME.npy``: a descriptor's (n, n) float64 distances between the report's
    ``model_names`` (as scored: float32 would merge near ties), written whole before its
    statistics are."""
    import os

    folder = out_dir / "distances"
    folder.mkdir(exist_ok=True)
    tmp = folder / f".{name}.partial"
    with open(tmp, "wb") as f:
        np.save(f, np.asarray(distances, dtype=np.float64))
    os.replace(tmp, folder / f"{name}.npy")


def _has_distances(out_dir, name: str, n: int) -> bool:
    """Whether ``out_dir/distances/NAME.npy`` holds an (n, n) matrix, as a resumed entry needs."""
    path = out_dir / "distances" / f"{name}.npy"
    try:
        return np.load(path, mmap_mode="r").shape == (n, n)
    except (OSError, ValueError):
        return False


def _keep_only_distances(out_dir, names: set[str]) -> None:
    """Remove from ``out_dir/distances`` the matrices this command wrote that are not one of these
    descriptors' (another run's, or a write a kill cut short); any other file is left alone."""
    kept = {f"{name}.npy" for name in names}
    for path in (out_dir / "distances").iterdir():
        if path.is_file() and path.name not in kept and _ours(path.name):
            path.unlink()


def _finished_descriptors(path, key: str) -> dict[str, dict]:
    """The descriptor entries, by name, that a killed run on the same bags, labels, seed and
    priors (``key``) wrote to the JSON lines at ``path``. The file is rewritten with just them,
    so that a line the kill cut short, or another run's, is not appended to."""
    import json
    import os

    done: dict[str, dict] = {}
    if not path.exists():
        return done
    lines = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if row.get("key") == key:
            done[row["entry"]["descriptor"]] = row["entry"]
            lines.append(line + "\n")
    kept = path.with_name(path.name + ".tmp")
    kept.write_text("".join(lines))
    os.replace(kept, path)  # atomic: a kill now leaves the old file or the new one
    return done


def main(argv: list[str] | None = None) -> int:
    """``python -m cgdb_mj.retrieval``: runs :func:`run` and prints its table; 2 on bad input."""
    import argparse
    import sys

    from cgdb_mj import __version__
    from cgdb_mj.cli import HelpFormatter
    from cgdb_mj.errors import CgdbInputError

    ap = argparse.ArgumentParser(prog="python -m cgdb_mj.retrieval",
                                 description="Precision/recall of CapSet_Ω, 3D Zernike and D2 on a PSB split (paper Fig. 2).",
                                 formatter_class=HelpFormatter)
    ap.add_argument("--psb", required=True,
                    help="a PSB-layout root: benchmark/db/.../m<id>.off and benchmark/classification/v1/base/<split>.cla")
    ap.add_argument("--split", default="train", choices=("train", "test"), help="the .cla split whose models are ranked")
    ap.add_argument("--out", required=True, help="directory for retrieval.json, retrieval.png, codebook.npz and distances/")
    ap.add_argument("--words", type=int, default=None,
                    help="codebook size (default: as build gives a store of the split: 1500; 8000 for 300 models or more)")
    ap.add_argument("--method", default=None, choices=("affinity_propagation", "kmeans"),
                    help="codebook: the paper's sparse affinity propagation, or MiniBatchKMeans (fast) (default: as "
                         "build: affinity_propagation; kmeans for 300 models or more)")
    ap.add_argument("--descriptor", default="rootsift", choices=("rootsift", "sift"),
                    help="the codebook's descriptor space (sift: the paper's raw SIFT)")
    ap.add_argument("--prior", type=float, default=DEFAULT_PRIOR,
                    help="also report CapSets with this Jaccard prior in words (0: eq. (3) only)")
    ap.add_argument("--codebook", default=None,
                    help="use this codebook instead of building one: a cgdb_mj store, or an .npz such as "
                         "another run's DIR/codebook.npz")
    ap.add_argument("--codebook-features", type=int, default=None,
                    help="build the codebook from a seeded subsample of this many face-view features (default: all)")
    ap.add_argument("--omegas", type=float, nargs="+", default=None, metavar="K",
                    help="the CapSets' solid angles in multiples of π (default: the paper's 0 1/3 1 2 4)")
    ap.add_argument("--workers", type=int, default=2, help="local processes describing the models")
    ap.add_argument("--scheduler", default=None, help="a Dask distributed scheduler address, instead of local processes")
    ap.add_argument("--limit", type=int, default=None, help="only the first N models")
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    args = ap.parse_args(argv)
    try:
        options = RetrievalOptions(n_words=args.words, method=args.method, descriptor=args.descriptor,
                                   codebook_path=args.codebook, limit=args.limit, codebook_features=args.codebook_features,
                                   prior=args.prior,
                                   omegas=PAPER_OMEGAS if args.omegas is None else tuple(k * np.pi for k in args.omegas))
        report = run(args.psb, args.split, args.out, options, workers=args.workers, scheduler=args.scheduler)
    except CgdbInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{report['models']} models, codebook {report['codebook']['words']} words "
          f"({report['codebook']['method']}, {report['codebook']['descriptor']}, "
          f"{report['codebook']['seconds']:.0f} s), "
          f"{report['views']['features_per_view']:.1f} features per view")
    print("averaged over queries; P@1st also averaged over classes (P@1st/c)")
    print(f"{'descriptor':28s} {'NN':>6s} {'FT':>6s} {'ST':>6s} {'DCG':>6s} {'P@1st':>6s} {'P@1st/c':>7s}")
    for d in report["descriptors"]:
        print(f"{d['descriptor']:28s} {d['nearest_neighbor']:6.3f} {d['first_tier']:6.3f} {d['second_tier']:6.3f} "
              f"{d['dcg']:6.3f} {d['precision_at_first_recall']:6.3f} {d['precision_at_first_recall_by_class']:7.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
