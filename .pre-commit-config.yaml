# pre-commit hooks: `pip install pre-commit && pre-commit install` (once per clone).
# ruff lints with the settings in pyproject.toml ([tool.ruff]); the project does not use a
# formatter. mypy ([tool.mypy]) needs the project's dependencies, so it runs from the
# project's own environment, on demand: `pre-commit run --hook-stage manual mypy`.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff
  - repo: https://github.com/pre-commit/pre-commit-hooks
    rev: v5.0.0
    hooks:
      - id: check-yaml
      - id: check-toml
      - id: check-added-large-files
        args: ["--maxkb=1024"]
  - repo: local
    hooks:
      - id: mypy
        name: mypy (project environment)
        entry: .venv/bin/python -m mypy
        language: system
        types: [python]
        pass_filenames: false
        stages: [manual]
