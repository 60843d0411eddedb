"""The committed results stay small enough for every clone to carry (docs/benchmarks.md)."""

from __future__ import annotations

from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
BUDGET = 25 * 2**20  # bytes


def test_benchmark_results_stay_within_their_budget():
    sizes = {p: p.stat().st_size for p in RESULTS.rglob("*") if p.is_file()}
    total = sum(sizes.values())
    largest = sorted(sizes, key=sizes.get, reverse=True)[:3]
    assert total <= BUDGET, (f"benchmarks/results holds {total / 2**20:.1f} MB, over its {BUDGET / 2**20:.0f} MB budget; "
                             f"largest: {[f'{p.relative_to(RESULTS)} {sizes[p] / 2**20:.1f} MB' for p in largest]}")
    # A sweep's records are kept archived (evaluate reads records.jsonl.xz as it reads records.jsonl).
    assert not list(RESULTS.rglob("records.jsonl")), "commit a sweep's records as records.jsonl.xz (xz -9e)"
    assert not list(RESULTS.rglob("records.jsonl.gz")), "recompress a sweep's records.jsonl.gz as records.jsonl.xz (xz -9e)"
