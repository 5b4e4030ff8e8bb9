# The same house rules as `make test` (which CI runs): ruff lint, ruff format, mypy over src/.
# Install once with `pre-commit install`; the hooks run the project's own .venv tools, so their
# versions are the ones pyproject.toml pins.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/python -m ruff check
        language: system
        types_or: [python, jupyter]
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/python -m ruff format --check
        language: system
        types_or: [python, jupyter]
      - id: mypy
        name: mypy (src/, basic mode)
        entry: .venv/bin/python -m mypy
        language: system
        pass_filenames: false
        files: ^src/
