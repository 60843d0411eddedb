#!/usr/bin/env bash
# Quick start, tests: install (with the test extras), then run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh test
# Two test processes (pytest-xdist): 9 min on 2 cores instead of 14 one at a time.
exec .venv/bin/python -m pytest -q -n 2 "$@"
