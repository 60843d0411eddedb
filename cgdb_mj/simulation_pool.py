"""The planner's simulations spread over worker processes, for a robot that plans again and again
on one store with several cores free.

A plan's two largest stages are simulations independent of one another: the cross-test (about
210 static closings) and the dynamic check (about 20 dynamic simulations, on the scan's hull and
on the neighbours). `SimulationPool` runs batches of them in ``workers`` processes, each with the
store open and its own cache of the neighbours' compiled models, and gives back what the same
simulations give in one process, result for result (a simulation depends only on its candidate
and model), so a plan made with it is the plan made without.

    with SimulationPool(db, hand, workers=4) as pool:
        for sensor in scans:
            plan = plan_from_scan(sensor, db, hand, pool=pool)

Starting the pool costs a second or two (each worker imports MuJoCo and unpickles the hand), and
each worker keeps its own models in memory: start it once, not per plan.
"""

from __future__ import annotations

import multiprocessing
import pickle
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from cgdb_mj.errors import CgdbInputError
from cgdb_mj.ranking import Candidate, TestModel, dynamic_simulate, static_simulate

# Batches per worker: enough that a worker finishing early takes another.
CHUNKS_PER_WORKER = 4

_WORKER: dict = {}


def _start_worker(store: str, hand_bytes: bytes, mu: float) -> None:
    from cgdb_mj.database import Database

    hand = pickle.loads(hand_bytes)
    _WORKER.update(db=Database(store), static=static_simulate(hand, mu=mu), dynamic=dynamic_simulate(hand, mu=mu))


def _ready(_: int) -> bool:
    return "db" in _WORKER


def _payload(kind: str, model) -> object:
    """A model of the pool's store by (name, scale): its ObjectModel, at its dynamic mass for
    "dynamic"; any other model travels with its payload."""
    from cgdb_mj.plan import _cache

    if model.payload is not None:
        return model.payload
    cache = _cache(_WORKER["db"])
    return (cache.dynamic_model if kind == "dynamic" else cache.object_model)(model.name, model.scale)


def _run(kind: str, pairs: list[tuple[Candidate, TestModel]]) -> list[tuple[bool, float]]:
    simulate = _WORKER[kind]
    out = []
    for c, m in pairs:
        r = simulate(c, TestModel(m.name, m.scale, m.T_sensor_model, _payload(kind, m)))
        out.append((bool(r[0]), float(r[1])))
    return out


class SimulationPool:
    """``workers`` processes that simulate ``hand`` (friction ``mu``: the store's planner μ when
    None) on models of the store ``db`` (a `cgdb_mj.database.Database`): `static` closings as the
    cross-test's `ranking.static_simulate` and `dynamic` analyses as the dynamic check's
    `ranking.dynamic_simulate`. Close it (or use ``with``) when done."""

    def __init__(self, db, hand, workers: int, mu: float | None = None):
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
            raise CgdbInputError(f"workers={workers!r}: give a positive number of processes")
        self.db, self.hand, self.workers = db, hand, workers
        self.mu = db.config.planner.mu if mu is None else float(mu)
        self._names = set(db.names)
        # Spawned, not forked: the parent's zarr and MuJoCo threads do not survive a fork (so a
        # script that starts a pool needs the `if __name__ == "__main__":` guard).
        self._pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_start_worker,
                                         initargs=(str(db.path), pickle.dumps(hand), self.mu))
        try:
            list(self._pool.map(_ready, range(workers)))  # a store or hand that fails, now
        except BrokenProcessPool as exc:
            self.close()
            raise CgdbInputError(f"SimulationPool: the workers could not start on {db.path} with {hand.name} "
                                 "(is the script's work under `if __name__ == \"__main__\":`?)") from exc

    def serves(self, model: TestModel) -> bool:
        """Whether the workers simulate ``model`` as given: a model of another name travels with
        its payload; one of the store's travels by name and scale, so its payload must be the
        planner's own (`plan._ModelCache`: the object model, or the dynamic one), or None."""
        if model.name not in self._names or model.payload is None:
            return True
        from cgdb_mj.plan import _cache

        return _cache(self.db).holds(model.payload, model.name, model.scale)

    def static(self, pairs: Sequence[tuple[Candidate, TestModel]]) -> list[tuple[bool, float]]:
        """(closed, ε) of each (candidate, model) pair's static closing, in order; a model of the
        store (by name and scale) is loaded by the worker, any other travels with its payload."""
        return self._map("static", pairs)

    def dynamic(self, pairs: Sequence[tuple[Candidate, TestModel]]) -> list[tuple[bool, float]]:
        """(held against every disturbance, ε) of each pair's dynamic analysis (squeeze protocol),
        in order; a model of the store is simulated at its dynamic mass (`masses.dynamic_object`)."""
        return self._map("dynamic", pairs)

    def _map(self, kind: str, pairs: Sequence[tuple[Candidate, TestModel]]) -> list[tuple[bool, float]]:
        if self._pool is None:
            raise CgdbInputError("this SimulationPool is closed")
        for _, m in pairs:
            if not self.serves(m):
                raise CgdbInputError(f"SimulationPool: {m.name} ×{m.scale:g} has a payload other than the store's own; "
                                     "give its payload under another name")
        # Store models go by name (each worker caches its own); the payload goes only for others.
        light = [(c, TestModel(m.name, m.scale, m.T_sensor_model) if m.name in self._names else m) for c, m in pairs]
        chunks = [c for c in np.array_split(np.arange(len(light)), self.workers * CHUNKS_PER_WORKER) if len(c)]
        parts = self._pool.map(_run, [kind] * len(chunks), [[light[i] for i in c] for c in chunks])
        return [r for part in parts for r in part]

    def close(self) -> None:
        """Stop the workers."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __enter__(self) -> SimulationPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
