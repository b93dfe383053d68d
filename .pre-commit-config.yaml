# The checks .ci/run makes, before a commit: `pip install pre-commit && pre-commit install`.
# Local hooks run the project's own ruff and mypy (pinned by pyproject's dev extras), so the
# versions here and in CI are the same ones.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: python -m ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: python -m ruff format --check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (the files [tool.mypy] names)
        entry: python -m mypy
        language: system
        pass_filenames: false
        types: [python]
