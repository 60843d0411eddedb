#!/usr/bin/env bash
# Quick start, tests: install (with the test extras), then run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh test
# Two test processes (pytest-xdist): 8.8 min on 2 cores for 727 tests (.ci/run, 2026-12-25).
exec .venv/bin/python -m pytest -q -n 2 "$@"
