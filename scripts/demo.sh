#!/usr/bin/env bash
# Quick start, main job: install, then grasp the YCB mug with the Barrett hand and print the best grasp
# (`.venv/bin/python -m cgdb_mj --hand panda` for the Panda gripper).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
exec .venv/bin/python -m cgdb_mj "$@"
