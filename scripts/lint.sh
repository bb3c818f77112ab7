#!/usr/bin/env bash
# The lint command: install what is needed, then run ruff (lint, then the formatter in check
# mode) and mypy on the packages pyproject.toml names (strict on the protocol layers and the
# drivers). Every tool runs even when an earlier one fails, so one run shows every finding;
# the exit status is non-zero if any tool failed, and the last line names those that did.
# Fix formatting with: .venv/bin/ruff format .
set -uo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh || exit 1
failed=()
run() {
    local name=$1
    shift
    echo "lint: $name" >&2
    "$@" || failed+=("$name")
}
run "ruff check" .venv/bin/ruff check .
run "ruff format --check" .venv/bin/ruff format --check .
run "mypy" .venv/bin/mypy
if [ ${#failed[@]} -gt 0 ]; then
    printf -v names '%s, ' "${failed[@]}"
    echo "lint: failed: ${names%, } (see its findings above)" >&2
    exit 1
fi
echo "lint: clean" >&2
