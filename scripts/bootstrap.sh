#!/usr/bin/env bash
# Create .venv (if missing) and install the project with its test tools; reinstall only when
# pyproject.toml or constraints.txt changed. pip's output goes to .venv/pip.log and is shown
# only if the install fails.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
stamp=.venv/.superscout-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ constraints.txt -nt "$stamp" ]; then
    echo "bootstrap: installing superscout and its dependencies into .venv (log: .venv/pip.log)" >&2
    if ! .venv/bin/python -m pip install -c constraints.txt -e '.[train,dev]' >.venv/pip.log 2>&1; then
        tail -n 40 .venv/pip.log >&2
        echo "bootstrap: pip install failed; the whole log is in .venv/pip.log" >&2
        exit 1
    fi
    touch "$stamp"
fi
