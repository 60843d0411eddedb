"""Other ways of ranking the same candidates, from an evaluate sweep's records alone.

Every record holds the cross-test (each candidate's ε on each test model), the alignment
fitnesses, the neighbours' retrieval distances and every candidate's static outcome on the
queried model itself, so a ranking rule can be tried without simulating anything again. Static
success only: the dynamic outcomes exist for the candidates the sweep judged (the top 5 of its
three orders), not for every candidate. Run:

    python benchmarks/ranking_study.py DIR [DIR ...] [--top 5] [--out FILE.json]

prints, per sweep directory, the share of queries with a static success within the first
n = 1..top candidates of each rule (each view set weighs the same, as in evaluate.json).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np


def _table(rec: dict) -> tuple[np.ndarray, list[tuple[str, float]]]:
    eps = np.array([[np.nan if e is None else e for e in row] for row in rec["cross_test"]["epsilon"]], float)
    models = [(n, float(s)) for n, s in rec["cross_test"]["models"]]
    return eps.reshape(len(rec["candidates"]), len(models)), models


def _votes(rec: dict, weight: Callable[[str, float], float] | None = None) -> np.ndarray:
    """Each other neighbour one vote (times ``weight(name, scale)``), shared between its scales."""
    eps, models = _table(rec)
    votes = np.zeros(len(eps))
    for name in sorted({n for n, _ in models}):
        cols = [j for j, (n, _) in enumerate(models) if n == name]
        tested = ~np.isnan(eps[:, cols])
        w = np.array([weight(name, models[j][1]) if weight else 1.0 for j in cols])
        hit = ((eps[:, cols] > 0) & tested) * w
        votes += np.where(tested.any(axis=1), hit.sum(axis=1) / np.maximum((tested * w).sum(axis=1), 1e-12), 0.0)
    return votes


def _mean_eps(rec: dict, own: bool = True) -> np.ndarray:
    eps, _ = _table(rec)
    good = eps > 0
    total = np.where(good, eps, 0.0).sum(axis=1)
    n = good.sum(axis=1).astype(float)
    if own:
        own_eps = np.array([max(c[3], 0.0) for c in rec["candidates"]])
        total, n = total + own_eps, n + (own_eps > 0)
    return np.where(n > 0, total / np.maximum(n, 1), 0.0)


def _order(*keys: np.ndarray) -> np.ndarray:
    """Indices best first by the keys (largest first, first key most significant), then given order."""
    n = len(keys[0])
    return np.lexsort((np.arange(n),) + tuple(-k for k in reversed(keys)))


def rules() -> dict[str, Callable[[dict], np.ndarray]]:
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
        eps, _ = _table(rec)
        return np.where(np.isnan(eps), np.inf, eps).min(axis=1)

    return {
        "paper (votes, mean ε with own)": lambda r: _order(_votes(r), _mean_eps(r)),
        "votes, mean ε of the tests alone": lambda r: _order(_votes(r), _mean_eps(r, own=False)),
        "votes, own ε": lambda r: _order(_votes(r), np.array([c[3] for c in r["candidates"]])),
        "votes, lowest tested ε": lambda r: _order(_votes(r), min_eps(r)),
        "votes weighted by fitness, mean ε": lambda r: _order(_votes(r, fitness(r)), _mean_eps(r)),
        "votes weighted by closeness, mean ε": lambda r: _order(_votes(r, closeness(r)), _mean_eps(r)),
        "votes, source fitness, mean ε": lambda r: _order(_votes(r), source_fitness(r), _mean_eps(r)),
        "votes x source fitness, mean ε": lambda r: _order(_votes(r) * source_fitness(r), _mean_eps(r)),
        "votes, less back-off, mean ε": lambda r: _order(_votes(r), -np.array(r["backoff"]), _mean_eps(r)),
        "votes, not backed off, mean ε": lambda r: _order(_votes(r), -(np.array(r["backoff"]) > 0).astype(float), _mean_eps(r)),
    }


def study(records: list[dict], top: int) -> dict[str, list[float]]:
    ok = [r for r in records if r["status"] == "ok" and "cross_test" in r]
    sets = sorted({r["view_set"] for r in ok})
    out = {}
    for name, rule in rules().items():
        per_set = []
        for f in sets:
            hits = []
            for r in (r for r in ok if r["view_set"] == f):
                static = np.array(r["static"], bool)
                order = rule(r) if len(static) else np.zeros(0, int)
                hits.append([bool(static[order[:n]].any()) for n in range(1, top + 1)])
            per_set.append(np.mean(hits, axis=0))
        out[name] = [round(float(x), 3) for x in np.mean(per_set, axis=0)]
        # The squeeze protocol's top-1 where the sweep judged that candidate dynamically.
        known = [(r["dynamic_squeeze"][r["evaluated"].index(int(rule(r)[0]))]) for r in ok
                 if len(r["static"]) and int(rule(r)[0]) in r["evaluated"]]
        out[name].append(f"squeeze top-1 {np.mean(known):.3f} on {len(known)}")
    # The sweep's own order, to check that the first rule is the one it used.
    out["(recorded order, static)"] = [round(float(x), 3) for x in np.mean(
        [np.mean([[bool(np.array(r["static"], bool)[r["orders"]["cross_test"][:n]].any()) for n in range(1, top + 1)]
                  for r in ok if r["view_set"] == f], axis=0) for f in sets], axis=0)]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--top", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    result = {}
    for d in args.dirs:
        records = [json.loads(x) for x in (d / "records.jsonl").read_text().splitlines() if x.strip()]
        result[str(d)] = study(records, args.top)
        print(f"\n{d} ({sum(r['status'] == 'ok' for r in records)} queries): static success within the first n")
        for name, row in result[str(d)].items():
            print(f"  {name:40s} " + " ".join(x if isinstance(x, str) else f"{x:.3f}" for x in row))
    if args.out:
        args.out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
