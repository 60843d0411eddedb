"""Every command line: --help shows the defaults, --version answers, a usage error is exit code 2."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

import cgdb_mj

COMMANDS = ["cgdb_mj", "cgdb_mj.build", "cgdb_mj.database", "cgdb_mj.retrieval", "cgdb_mj.plan", "cgdb_mj.evaluate"]
# An option with a default each command's --help must show.
DEFAULTS = {"cgdb_mj": "--n N .*\\(default: 100\\)", "cgdb_mj.build": "--words WORDS .*\\(default: 1500; 8000 for a source of 300 models or more\\)",
            "cgdb_mj.retrieval": "--workers WORKERS .*\\(default: 2\\)", "cgdb_mj.plan": "--k K .*\\(default: 3\\)",
            "cgdb_mj.evaluate": "--top TOP .*\\(default: 5\\)"}


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("command", COMMANDS)
def test_help_version_and_usage_errors(command):
    help_ = _run(command, "--help")
    assert help_.returncode == 0 and help_.stdout.startswith(f"usage: python -m {command} ")
    text = " ".join(help_.stdout.split())  # argparse wraps help lines
    if command in DEFAULTS:
        assert re.search(DEFAULTS[command], text), text
    # A flag, or an option left out by default, says nothing more than its help.
    assert "(default: False)" not in text and "(default: None)" not in text, text
    # Every option says what it does: help on its line, or on the next one, indented.
    lines = help_.stdout.splitlines()
    for i, line in enumerate(lines):
        if re.match(r"^  -", line) and not line.startswith("  -h, --help"):
            same_line = re.search(r"\S  +\S", line.strip())
            next_line = i + 1 < len(lines) and re.match(r"^ {10,}\S", lines[i + 1])
            assert same_line or next_line, f"{command}: {line.strip()} has no help"
    version = _run(command, "--version")
    assert version.returncode == 0 and version.stdout.strip() == f"python -m {command} {cgdb_mj.__version__}"
    bad = _run(command, "--no-such-option")  # or a required argument missing: both usage errors
    assert bad.returncode == 2 and "error: " in bad.stderr and "Traceback" not in bad.stderr


def test_the_version_is_the_packages():
    from importlib.metadata import PackageNotFoundError, version

    assert re.fullmatch(r"\d+\.\d+\.\d+", cgdb_mj.__version__)
    try:
        installed = version("cgdb_mj")
    except PackageNotFoundError:  # run from a checkout that was never installed
        pytest.skip("cgdb_mj is not installed")
    assert installed == cgdb_mj.__version__


def test_public_names_survive_importing_every_submodule():
    """`from cgdb_mj import NAME` gives the function or class after any submodule has been imported
    (a submodule of the same name would replace it on the package)."""
    import importlib
    import pkgutil

    for m in pkgutil.walk_packages(cgdb_mj.__path__, "cgdb_mj."):
        if not m.name.endswith("__main__"):
            importlib.import_module(m.name)
    shadowed = [n for n in cgdb_mj.__all__ if type(getattr(cgdb_mj, n)).__name__ == "module"]
    assert not shadowed, f"public names that are submodules too: {shadowed}"


def test_an_out_folder_is_the_commands_own_or_left_alone(tmp_path):
    """--out: a new or empty folder becomes the command's (marked), its own marked folder is taken
    again, and a folder it did not write (a user's, another command's) or a file is refused untouched."""
    from cgdb_mj.cli import own_out_dir
    from cgdb_mj.errors import CgdbInputError

    new = tmp_path / "new" / "deeper"
    assert own_out_dir(new, "plan", make=False) == new and not (tmp_path / "new").exists()  # checked only
    assert own_out_dir(new, "plan") == new and (new / ".cgdb_mj-plan").is_file()
    (new / "plan.json").write_text("{}")
    assert own_out_dir(new, "plan", make=False) == own_out_dir(new, "plan") == new  # its own, run again
    empty = tmp_path / "empty"
    empty.mkdir()
    assert own_out_dir(empty, "plan") == empty and (empty / ".cgdb_mj-plan").is_file()
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "notes.md").write_text("mine")
    for folder, command in ((theirs, "plan"), (new, "retrieval")):
        for make in (False, True):
            with pytest.raises(CgdbInputError, match="did not write"):
                own_out_dir(folder, command, make=make)
    assert [p.name for p in theirs.iterdir()] == ["notes.md"] and not (new / ".cgdb_mj-retrieval").exists()
    with pytest.raises(CgdbInputError, match="is a file"):
        own_out_dir(theirs / "notes.md", "plan")
