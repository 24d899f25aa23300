# pre-commit hooks: `pip install pre-commit && pre-commit install` once per clone.
# Local hooks that run the ruff and mypy of the environment (`pip install -e '.[test]'`), so
# nothing is fetched when they run and they check with the same versions as .ci/run.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (public API, configured in pyproject.toml)
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false
