#!/usr/bin/env bash
# The main job on the emulated robot: install what is needed, then run it.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
exec .venv/bin/scoutctl quickstart "$@"
