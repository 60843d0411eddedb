"""Where work runs: a local pool's workers share the cores among their per-model threads."""

from __future__ import annotations

from cgdb_mj import parallel


def test_a_local_pools_workers_share_the_cores(monkeypatch):
    monkeypatch.delenv(parallel.THREADS_ENV, raising=False)
    assert parallel.model_threads() == parallel.available_cores()
    submit, _, close = parallel.executor(2)
    try:
        assert submit(parallel.model_threads).result() == max(1, parallel.available_cores() // 2)
    finally:
        close()
