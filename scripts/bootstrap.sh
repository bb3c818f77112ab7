#!/usr/bin/env bash
# Create .venv (if missing) and install the project with its test tools; reinstall only when
# pyproject.toml or constraints.txt changed. The install says what it is doing and how long it
# usually takes, shows pip's own progress on stderr, and keeps the whole log in .venv/pip.log
# (its tail is repeated if pip fails). Works the same without a terminal (CI); stdout is left
# to the command that follows (scripts/test.sh runs pytest next).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    echo "bootstrap: creating .venv with $PY" >&2
    if ! "$PY" -m venv .venv; then
        echo "bootstrap: '$PY -m venv .venv' failed; install Python 3.11 or later with its venv module (Debian/Ubuntu: apt install python3-venv), or set PYTHON=/path/to/python3" >&2
        exit 1
    fi
fi
stamp=.venv/.superscout-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ constraints.txt -nt "$stamp" ]; then
    # How many packages pyproject names besides torch (runtime and test tools), for the message.
    others=$(.venv/bin/python - 2>/dev/null <<'PYTHON' || true
import tomllib
project = tomllib.load(open("pyproject.toml", "rb"))["project"]
names = project["dependencies"] + project.get("optional-dependencies", {}).get("dev", []) + project.get("optional-dependencies", {}).get("train", [])
print(sum(1 for name in names if not name.startswith("torch")))
PYTHON
)
    echo "bootstrap: installing superscout with torch (CPU build) and ${others:-its} other packages (with what they need) into .venv;" \
         "usually 1-2 minutes on a fresh machine, seconds when only superscout changed." \
         "pip's progress follows (whole log: .venv/pip.log)" >&2
    # pip's own output (progress bars on a terminal, one line per step without one) goes to
    # stderr; --log keeps the whole, verbose log, started afresh for each install.
    : >.venv/pip.log
    if ! .venv/bin/python -m pip install --log .venv/pip.log -c constraints.txt -e '.[train,dev]' >&2; then
        echo "bootstrap: pip install failed; the last lines of its log:" >&2
        tail -n 20 .venv/pip.log >&2
        echo "bootstrap: the whole log is in .venv/pip.log" >&2
        exit 1
    fi
    touch "$stamp"
    echo "bootstrap: done" >&2
fi
