"""Other ways of ranking the same candidates, from an evaluate sweep's records alone.

Every record holds the cross-test (each candidate's ε on each test model), the alignment
fitnesses, the neighbours' retrieval distances and every candidate's static outcome on the
queried model itself (in a sweep run with ``--judge-all``, as the committed ones were), so a
ranking rule can be tried without simulating anything again. Static success only: the dynamic
outcomes exist for the candidates the sweep judged (the top 5 of its three orders), not for every
candidate. Run:

    python benchmarks/ranking_study.py DIR [DIR ...] [--top 5] [--out FILE.json]

prints, per sweep directory, the share of queries with a static success within the first
n = 1..top candidates of each rule (each view set weighs the same, as in evaluate.json).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from cgdb_mj.evaluate import load_sweep, record_cross_test
from cgdb_mj.provenance import write_result
from cgdb_mj.ranking import cross_test_scores


def _scores(rec: dict, own: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The paper's votes and mean ε (`ranking.cross_test_scores`); ``own=False``: the mean ε of
    the tests alone."""
    cands, table = record_cross_test(rec)
    if not own:
        cands = [replace(c, own_epsilon=-1.0) for c in cands]
    return cross_test_scores(cands, table)


def _weighted_votes(rec: dict, weight: Callable[[str, float], float]) -> np.ndarray:
    """Votes with each test model's closure counted ``weight(name, scale)`` times (a neighbour's
    weights normalised over its tested scales, as the paper's vote is shared between them)."""
    _, table = record_cross_test(rec)
    w = np.array([weight(n, s) for n, s in zip(table.models, table.scales)])
    votes = np.zeros(len(table.closed))
    for name in sorted(set(table.models)):
        cols = np.array(table.models) == name
        tested, hits = table.tested[:, cols], table.closed[:, cols] & table.tested[:, cols]
        norm = (tested * w[cols]).sum(axis=1)
        votes += np.where(tested.any(axis=1), (hits * w[cols]).sum(axis=1) / np.maximum(norm, 1e-12), 0.0)
    return votes


def _order(*keys: np.ndarray) -> np.ndarray:
    """Indices best first by the keys (largest first, first key most significant), then given order."""
    n = len(keys[0])
    return np.lexsort((np.arange(n),) + tuple(-k for k in reversed(keys)))


Rule = Callable[[dict, np.ndarray, np.ndarray], np.ndarray]
RECORDED = "(recorded order, static)"


def rules() -> dict[str, Rule]:
    """Each rule: (record, the paper's votes, its mean ε) -> candidate indices, best first."""
    def fitness(rec):
        fit = {(n, float(s)): f for n, s, f in rec["fitness"]}
        return lambda name, scale: fit.get((name, scale), 0.0)

    def closeness(rec):
        dist = dict(zip(rec["neighbours"], rec["distances"]))
        return lambda name, scale: 1.0 - dist.get(name, 1.0)

    def source_fitness(rec):
        fit = {(n, float(s)): f for n, s, f in rec["fitness"]}
        return np.array([fit.get((c[0], float(c[1])), 0.0) for c in rec["candidates"]])

    def min_eps(rec):
        _, table = record_cross_test(rec)
        return np.where(table.tested, table.epsilon, np.inf).min(axis=1)

    def moved(rec):
        return (np.array(rec["backoff"]) > 0).astype(float)

    return {
        "paper (votes, mean ε with own)": lambda r, v, e: _order(v, e),
        "votes, mean ε of the tests alone": lambda r, v, e: _order(v, _scores(r, own=False)[1]),
        "votes, own ε": lambda r, v, e: _order(v, np.array([c[3] for c in r["candidates"]])),
        "votes, lowest tested ε": lambda r, v, e: _order(v, min_eps(r)),
        "votes weighted by fitness, mean ε": lambda r, v, e: _order(_weighted_votes(r, fitness(r)), e),
        "votes weighted by closeness, mean ε": lambda r, v, e: _order(_weighted_votes(r, closeness(r)), e),
        "votes, source fitness, mean ε": lambda r, v, e: _order(v, source_fitness(r), e),
        "votes x source fitness, mean ε": lambda r, v, e: _order(v * source_fitness(r), e),
        "votes, less back-off, mean ε": lambda r, v, e: _order(v, -np.array(r["backoff"]), e),
        "votes, not backed off, mean ε (the library's rank)": lambda r, v, e: _order(v, -moved(r), e),
        # The sweep's own order: the library's rank gives it back (the paper's, when nothing was cleared).
        RECORDED: lambda r, v, e: np.asarray(r["orders"]["cross_test"], int),
    }


def study(records: list[dict], top: int) -> dict[str, list]:
    ok = [r for r in records if r["status"] == "ok" and "cross_test" in r]
    if any(None in r["static"] for r in ok):
        raise SystemExit("these records judge each order only up to its first success: a ranking study needs every "
                         "candidate's static outcome; sweep with `python -m cgdb_mj.evaluate ... --judge-all`")
    scores = [_scores(r) if r["static"] else None for r in ok]  # once per record, for every rule
    in_set = {f: np.array([r["view_set"] == f for r in ok]) for f in sorted({r["view_set"] for r in ok})}
    out: dict[str, list] = {}
    for name, rule in rules().items():
        orders = [rule(r, *sc) if sc is not None else np.zeros(0, int) for r, sc in zip(ok, scores)]
        hits = np.array([[bool(np.asarray(r["static"], bool)[o[:n]].any()) for n in range(1, top + 1)]
                         for r, o in zip(ok, orders)])
        out[name] = [round(float(x), 3) for x in np.mean([hits[m].mean(axis=0) for m in in_set.values()], axis=0)]
        if name != RECORDED:
            # The squeeze protocol's top-1 where the sweep judged that candidate dynamically (null:
            # not simulated, an order having succeeded before it).
            judged = [dict(zip(r["evaluated"], r["dynamic_squeeze"])).get(int(o[0])) if len(o) else None
                      for r, o in zip(ok, orders)]
            known = [x for x in judged if x is not None]
            out[name].append(f"squeeze top-1 {np.mean(known):.3f} on {len(known)}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--top", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    result = {}
    for d in args.dirs:
        records, _ = load_sweep(d)
        result[str(d)] = study(records, args.top)
        print(f"\n{d} ({sum(r['status'] == 'ok' for r in records)} queries): static success within the first n")
        for name, row in result[str(d)].items():
            print(f"  {name:40s} " + " ".join(x if isinstance(x, str) else f"{x:.3f}" for x in row))
    if args.out:
        write_result(args.out, result)


if __name__ == "__main__":
    main()
