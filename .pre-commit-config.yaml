# pre-commit install  (then these run on every commit; CI runs the same checks in .ci/run)
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7  # keep in step with the ruff of the dev extra
    hooks:
      - id: ruff-check
      - id: ruff-format
  - repo: local
    hooks:
      - id: lint-imports
        name: lint-imports (layer contracts in pyproject.toml)
        entry: lint-imports
        language: system  # the project's venv: it imports nothing, but reads the package
        pass_filenames: false
        types: [python]
