# Optional: `pre-commit install` runs the same checks as scripts/lint.sh before each commit,
# with the project's own tools from .venv (run scripts/bootstrap.sh first), so the versions
# match CI's and nothing is downloaded.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check --force-exclude
        language: system
        types: [python]
      # mypy checks the packages pyproject.toml names as a whole (a single file loses the
      # strict overrides' context), so it ignores the staged file list.
      - id: mypy
        name: mypy
        entry: .venv/bin/mypy
        language: system
        types: [python]
        pass_filenames: false
