"""A result file names the command line and the commit that made it, so a committed figure can be
traced without the docs (cgdb_mj.provenance)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

from cgdb_mj.provenance import source_commit, stamp, write_result

ROOT = Path(__file__).resolve().parents[1]
SWEEPS = ROOT / "benchmarks" / "results" / "evaluate"


def test_a_result_carries_its_command_and_commit(tmp_path):
    path = tmp_path / "results" / "r.json"  # its folder made
    write_result(path, {"figure": 0.5}, command=["python", "bench.py", "--n", "3"])
    written = json.loads(path.read_text())
    assert written["figure"] == 0.5
    assert written["provenance"]["command"] == ["python", "bench.py", "--n", "3"]
    assert written["provenance"]["cgdb_mj_commit"] == source_commit()
    assert written["provenance"]["mujoco"] and written["provenance"]["numpy"]
    assert stamp()["command"] == ["python", *sys.argv]  # by default this process's command line
    assert stamp([])["command"] == []  # a command given, even an empty one, is the one recorded


def test_a_library_not_installed_is_recorded_as_none(monkeypatch):
    """`versions`: None, not a made-up version, for a distribution this environment lacks."""
    from cgdb_mj import provenance

    monkeypatch.setattr(provenance, "DISTRIBUTIONS", ("numpy", "cgdb-mj-no-such-distribution"))
    got = provenance.versions()
    assert got["cgdb-mj-no-such-distribution"] is None
    assert got["numpy"] == __import__("numpy").__version__ and got["python"] == sys.version.split()[0]


def test_a_benchmark_run_from_the_shell_records_its_command_line(tmp_path):
    out = tmp_path / "cmp.json"
    args = ["benchmarks/compare_sweeps.py", str(SWEEPS / "robot_primitives"), str(SWEEPS / "robot_primitives_paper"),
            "--out", str(out)]
    subprocess.run([sys.executable, *args], cwd=ROOT, check=True, capture_output=True, timeout=120)
    prov = json.loads(out.read_text())["provenance"]
    assert prov["command"] == ["python", *args] and prov["cgdb_mj_commit"] == source_commit()


def test_every_benchmark_writes_its_json_through_write_result():
    # A benchmark that writes JSON itself would leave its figures without a command or commit.
    direct = re.compile(r"json\.dump\(|write_text\(json\.dumps")
    offenders = [p.name for p in sorted((ROOT / "benchmarks").glob("*.py")) if direct.search(p.read_text())]
    assert not offenders, f"write these benchmarks' results with cgdb_mj.provenance.write_result: {offenders}"


def test_a_commit_reads_dirty_when_the_package_a_script_or_an_asset_changed_not_a_result(tmp_path):
    # A checkout of the project's shape: the package, a benchmark script and a committed result.
    files = {"cgdb_mj/core.py": "X = 1\n", "benchmarks/bench.py": "N = 1\n", "benchmarks/results/r.json": "{}\n",
             "README.md": "readme\n", "assets/hand/hand.xml": "<mujoco/>\n"}
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t", *args],
                       check=True, capture_output=True, timeout=30)

    git("init", "-q")
    git("add", "-A")
    git("commit", "-qm", "start")
    head = subprocess.run(["git", "-C", str(tmp_path), "rev-parse", "HEAD"], capture_output=True, text=True,
                          check=True).stdout.strip()
    assert source_commit(tmp_path) == head
    (tmp_path / "benchmarks/results/r.json").write_text('{"figure": 1}\n')  # a result rewritten: still clean
    (tmp_path / "README.md").write_text("edited\n")
    assert source_commit(tmp_path) == head
    (tmp_path / "benchmarks/bench.py").write_text("N = 2\n")  # a benchmark script edited
    assert source_commit(tmp_path) == head + "+dirty"
    git("checkout", "--", "benchmarks/bench.py")
    (tmp_path / "cgdb_mj/core.py").write_text("X = 2\n")  # the package edited
    assert source_commit(tmp_path) == head + "+dirty"
    git("checkout", "--", "cgdb_mj/core.py")
    (tmp_path / "benchmarks/new_study.py").write_text("N = 3\n")  # a script not yet added
    assert source_commit(tmp_path) == head + "+dirty"
    (tmp_path / "benchmarks/new_study.py").unlink()
    (tmp_path / "benchmarks/results/new.json").write_text("{}\n")  # a new result: still clean
    assert source_commit(tmp_path) == head
    (tmp_path / "assets/hand/hand.xml").write_text("<mujoco model='h'/>\n")  # a hand model: the package loads it
    assert source_commit(tmp_path) == head + "+dirty"
    assert source_commit(tmp_path / "cgdb_mj") is None  # not a checkout's root


def test_a_checkout_git_cannot_read_has_no_commit(tmp_path):
    # A .git that points nowhere (a moved worktree): git fails, and the result says "unknown".
    (tmp_path / ".git").write_text("gitdir: /nonexistent/cgdb_mj/worktree\n")
    assert source_commit(tmp_path) is None
