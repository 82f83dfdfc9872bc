# pre-commit hooks, all local: nothing is cloned or downloaded.
#   pip install -e ".[dev]"      # ruff (pinned, the version CI uses) and pre-commit
#   pre-commit install           # then they run on every `git commit`
#   pre-commit run --all-files   # or by hand (ruff format rewrites files)
# The ruff hooks run the ruff of the active environment on the paths CI lints
# (.ci/run: ruff check / ruff format --check jaxadmm tests experiments).
minimum_pre_commit_version: "3.2.0"
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        files: ^(jaxadmm|tests|experiments)/
        require_serial: true
      - id: ruff-format
        name: ruff format
        entry: ruff format --force-exclude
        language: system
        types_or: [python, pyi]
        files: ^(jaxadmm|tests|experiments)/
        require_serial: true
      # hygiene, with pre-commit's built-in pygrep (offline; these report, they do not fix)
      - id: no-merge-conflict-markers
        name: no merge-conflict markers
        entry: '^(<<<<<<< |=======$|>>>>>>> )'
        language: pygrep
        types: [text]
      - id: no-trailing-whitespace
        name: no trailing whitespace
        entry: '[ \t]+$'
        language: pygrep
        types: [text]
        exclude: \.md$  # two trailing spaces are a Markdown line break
      - id: newline-at-end-of-file
        name: newline at end of file
        entry: '[^\n]\Z'
        args: [--multiline]
        language: pygrep
        types: [text]
      - id: check-toml
        name: TOML files parse
        entry: python -c "import sys, tomllib; [tomllib.load(open(f, 'rb')) for f in sys.argv[1:]]"
        language: system
        types: [toml]
  - repo: meta
    hooks:
      - id: check-hooks-apply
      - id: check-useless-excludes
