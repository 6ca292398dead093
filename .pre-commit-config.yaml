# Local checks, the same ones CI runs: `pip install ".[lint]" && pre-commit install`, then they run on every commit
# (`pre-commit run --all-files` runs them on the whole tree). Settings live in pyproject.toml ([tool.ruff], [tool.mypy]).
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.5
    hooks:
      - id: ruff
        files: ^(stlgen|tests|benchmarks)/
  - repo: local
    hooks:
      - id: mypy
        name: mypy stlgen
        entry: python3 -m mypy stlgen
        language: system
        types: [python]
        pass_filenames: false
      - id: import-linter
        name: import contracts (pyproject.toml [tool.importlinter])
        entry: env PYTHONPATH=. lint-imports
        language: system
        types: [python]
        pass_filenames: false
