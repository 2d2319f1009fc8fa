# `pre-commit install` once (after `pip install -e '.[dev]'`); the hooks run the dev extra's
# pinned ruff and mypy from the environment (language: system), so a hook and .ci/run agree.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: ruff format --force-exclude
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy (pggbench/)
        # the whole package, as configured in pyproject.toml, not the staged files alone
        entry: mypy
        language: system
        pass_filenames: false
        files: ^(pggbench/|pyproject\.toml$)
