"""The benchmark scripts whose output the docs quote, on committed sweeps' real records:
`replay_records` (two sweeps' records identical, timings aside), `sweep_time` (where a sweep's
worker time went) and `headline` (the README's headline table and its bold)."""

from __future__ import annotations

import copy
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks import headline as headline_mod
from benchmarks import replay_records, sweep_time
from cgdb_mj.evaluate import PROTOCOLS, _records_text, load_sweep
from tests.conftest import table_figures

SWEEPS = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "evaluate"
SMALL = "robot_ycb_left_out"  # 9 models, 54 records, a runs.jsonl, the scan-hull baseline


def _read(folder: Path) -> list[dict]:
    text, _ = _records_text(folder / "records.jsonl")
    return [json.loads(line) for line in text.splitlines()]


def _sweep_copy(dst: Path, records: list[dict], src: str = SMALL, runs: list[dict] | None = None) -> Path:
    """A sweep folder at ``dst``: ``src``'s marker and report, ``records`` as its records.jsonl."""
    dst.mkdir(parents=True)
    for name in (".cgdb_mj-evaluate", "evaluate.json", "runs.jsonl"):
        if (SWEEPS / src / name).is_file():
            shutil.copy(SWEEPS / src / name, dst / name)
    (dst / "records.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    if runs is not None:
        (dst / "runs.jsonl").write_text("".join(json.dumps(r) + "\n" for r in runs))
    return dst


@pytest.fixture(scope="module")
def small() -> list[dict]:
    return _read(SWEEPS / SMALL)


def _replay(monkeypatch, tmp_path, a: Path, b: Path) -> dict:
    out = tmp_path / "replay.json"
    monkeypatch.setattr(sys, "argv", ["replay_records.py", str(a), str(b), "--json", str(out)])
    replay_records.main()
    return json.loads(out.read_text())


# --- replay_records ------------------------------------------------------------------------

def test_a_sweep_run_again_with_other_timings_replays_identically(monkeypatch, tmp_path, small):
    again = copy.deepcopy(small)
    for r in again:  # every timing a second run would change, and only those
        r["seconds"] = {k: v * 2 + 1 for k, v in r["seconds"].items()}
        r["mj_collision_us"] += 3.0
        r["scan_hull"]["seconds"] += 1.0
    b = _sweep_copy(tmp_path / "b", again)
    res = _replay(monkeypatch, tmp_path, SWEEPS / SMALL, b)
    assert (res["records_a"], res["records_b"], res["common"], res["identical"]) == (54, 54, 54, 54)
    assert res["differing"] == {}


def test_a_replay_names_each_record_and_field_that_differs(monkeypatch, tmp_path, small):
    b_records = copy.deepcopy(small)
    r0, r1, r2 = b_records[0], b_records[7], b_records[20]
    r0["static"][0] = not r0["static"][0]  # a real outcome changed
    r1["scan_hull"]["epsilon"][0] += 1e-9  # the hull baseline's figures are compared too
    del r2["reason_squeeze"]  # a field one side lacks
    dropped = b_records.pop()  # and a record only in a
    b = _sweep_copy(tmp_path / "b", b_records)
    res = _replay(monkeypatch, tmp_path, SWEEPS / SMALL, b)
    assert (res["records_a"], res["records_b"], res["common"], res["identical"]) == (54, 53, 53, 50)
    key = lambda r: f"{r['model']} {r['view_set']}"  # noqa: E731
    assert res["differing"] == {key(r0): [".static"], key(r1): [".scan_hull.epsilon"], key(r2): [".reason_squeeze"]}
    assert key(dropped) not in res["differing"]
    assert res["a"] == str(SWEEPS / SMALL) and res["b"] == str(b)


# --- sweep_time ----------------------------------------------------------------------------

def test_a_sweeps_worker_time_is_split_by_stage_per_model(small):
    s = sweep_time.summary(small, top=5)
    models = {r["model"] for r in small}
    query = sum(r["seconds"]["query"] for r in small)  # a query's worker time, planner and judging
    assert s["models"] == len(models) == 9
    assert s["seconds_per_model"] == round(query / 9, 2)
    # The stages the docs quote shares of: the planner's and the judging's.
    assert list(s["stage_share"]) == ["judge_dynamic", "cross_test", "verify", "align", "judge_static", "scale"]
    for k in sweep_time.STAGES:
        stage = sum(r["seconds"][k] for r in small)
        assert s["stage_share"][k] == round(stage / query, 3), k
        assert s["stage_seconds_per_model"][k] == round(stage / 9, 2), k
    assert 0.5 < sum(s["stage_share"].values()) < 1  # the stages are most of a query's time, not all
    assert s["plan_median_seconds"] == round(float(np.median([r["seconds"]["total"] for r in small])), 3)
    assert s["mj_collision_us"] == float(np.median([r["mj_collision_us"] for r in small]))
    # Simulations run (either protocol) of those judging every evaluated candidate would run.
    run = sum(x is not None for r in small for p in PROTOCOLS for x in r[f"dynamic_{p}"])
    assert s["dynamic_simulated"] == [run, 2 * sum(len(r["evaluated"]) for r in small)]
    assert 0 < run < s["dynamic_simulated"][1]
    # Closings made, closed or not, of the candidates.
    made = sum(x is not None for r in small for x in r["static"])
    assert s["static_closed"] == [made, sum(len(r["static"]) for r in small)]
    assert made > sum(x is True for r in small for x in r["static"])
    # No projection: most records did not close every candidate.
    assert "seconds_per_model_first_closure" not in s and "first_closure_closings" not in s
    # A failed query holds no timings and is left out of them; its model still counts.
    failed = small + [{"model": "026_sponge", "view_set": 6, "status": "error", "reason": "died"}]
    assert sweep_time.summary(failed, top=5) == s


def _first_closure(rec: dict, top: int) -> int:
    """The closings of the docstring's rule: each order's first ``top`` in rank order up to its
    first closure; if none of those closed, the candidates in index order up to the first that does."""
    made: set[int] = set()
    for order in rec["orders"].values():
        for j in order[:top]:
            made.add(j)
            if rec["static"][j]:
                break
    if not any(rec["static"][j] for j in made):
        for j in range(len(rec["static"])):
            made.add(j)
            if rec["static"][j]:
                break
    return len(made)


def test_a_judge_all_sweep_projects_its_time_at_the_first_closure():
    records, config = load_sweep(SWEEPS / "default_db")  # --judge-all: every candidate closed
    assert config.judge_all and config.top == 5
    part = [r for r in records if r["model"] in sweep_time.written_first(records, 6)]
    assert len({r["model"] for r in part}) == 6
    s = sweep_time.summary(part, config.top)
    needed = [_first_closure(r, config.top) if r["static"] else 0 for r in part]
    assert s["first_closure_closings"] == sum(needed)
    assert 0 < sum(needed) < sum(len(r["static"]) for r in part)
    saved = sum(r["seconds"]["judge_static"] * (1 - n / len(r["static"])) for r, n in zip(part, needed) if r["static"])
    total = sum(r["seconds"]["query"] for r in part)
    assert s["seconds_per_model_first_closure"] == round((total - saved) / 6, 2)
    assert s["seconds_per_model_first_closure"] < s["seconds_per_model"]
    # One record that did not close every candidate, and there is no projection.
    mixed = copy.deepcopy(part)
    mixed[0]["static"][-1] = None
    assert "seconds_per_model_first_closure" not in sweep_time.summary(mixed, config.top)


def test_a_sweeps_first_models_are_those_written_first_in_every_folder(monkeypatch, tmp_path, small):
    written = list(dict.fromkeys(r["model"] for r in small))
    assert written != sorted(written)  # the order written is not the names'
    assert sweep_time.written_first(small, 3) == set(written[:3])
    runs = [json.loads(line) for line in (SWEEPS / SMALL / "runs.jsonl").read_text().splitlines()]
    runs.append({**runs[0], "wall_seconds": 10.0})  # a resumed sweep: its runs' wall times add up
    a = _sweep_copy(tmp_path / "a", small, runs=runs)
    b = _sweep_copy(tmp_path / "b", small[::-1])  # the same records, written in the other order
    out = tmp_path / "time.json"
    monkeypatch.setattr(sys, "argv", ["sweep_time.py", str(a), str(b), "--first", "3", "--out", str(out)])
    sweep_time.main()
    res = json.loads(out.read_text())
    head = [r for r in small if r["model"] in written[:3]]
    rest = [r for r in small if r["model"] not in written[:3]]
    assert res[str(a)]["first"] == sweep_time.summary(head, 5) and res[str(a)]["first"]["models"] == 3
    assert res[str(a)]["rest"] == sweep_time.summary(rest, 5) and res[str(a)]["rest"]["models"] == 6
    # b's first part is a's first models, not the ones b wrote first.
    assert res[str(b)]["first"] == res[str(a)]["first"] and res[str(b)]["rest"] == res[str(a)]["rest"]
    assert res[str(a)]["wall_seconds"] == round(runs[0]["wall_seconds"] + 10.0, 1)
    assert res[str(b)]["wall_seconds"] == runs[0]["wall_seconds"]


# --- headline ------------------------------------------------------------------------------

def test_the_headline_recomputes_its_committed_figures_from_the_sweeps(tmp_path):
    committed = json.loads((SWEEPS / "robot_headline.json").read_text())
    for name in (SMALL, f"{SMALL}_paper", "robot_primitives"):  # robot_primitives without its paper sweep
        shutil.copytree(SWEEPS / name, tmp_path / name)
    paper_report = tmp_path / f"{SMALL}_paper" / "evaluate.json"
    rep = json.loads(paper_report.read_text())
    rep["queries_failed"] = 2  # the paper's sweep's failures are not the shipped planner's
    paper_report.write_text(json.dumps(rep))
    table = headline_mod.headline(tmp_path)
    assert list(table) == [name for _, name in headline_mod.SETS]
    assert table[SMALL] == committed[SMALL]
    assert table[SMALL]["failed"] == 0
    for name in ("robot_psb_train", "robot_primitives", "robot_default_db"):
        assert "missing" in table[name] and "vs_paper" not in table[name], name
    assert "| not run: " in headline_mod.markdown(table)


def _cells(table: dict, name: str) -> list[list[str]]:
    """The figure cells of a set's shipped, paper's and scan-hull rows."""
    lines = headline_mod.markdown(table).splitlines()
    at = next(i for i, line in enumerate(lines) if f"(`{name}`)" in line)
    return table_figures(lines[at:at + 3])


def test_a_headline_figure_is_bold_only_where_its_interval_excludes_0():
    table = json.loads((SWEEPS / "robot_headline.json").read_text())
    rows, hull = table[SMALL]["vs_paper"]["static"], table[SMALL]["vs_hull"]["static"]
    rows["top 1"]["95% interval"] = [0.0, 0.2]  # touches 0: does not exclude it
    rows["top 4"]["95% interval"] = [0.001, 0.2]
    hull["top 1"]["95% interval"] = [0.0, 0.3]
    hull["top 4"]["95% interval"] = [0.01, 0.3]
    shipped, paper, scan_hull = (row[0] for row in _cells(table, SMALL))
    t1, t4 = (f"{rows[f'top {n}']['b']:.2f}" for n in (1, 4))
    assert shipped == f"{t1} / **{t4}**"
    h1, h4 = (f"{hull[f'top {n}']['b']:.2f}" for n in (1, 4))
    assert scan_hull == f"{h1} / **{h4}**"
    # The paper's figures are never bold, even where the shipped planner is clearly below them.
    rows["top 1"]["95% interval"] = rows["top 4"]["95% interval"] = [-0.2, -0.01]
    shipped, paper, _ = (row[0] for row in _cells(table, SMALL))
    assert "**" not in shipped and "**" not in paper
