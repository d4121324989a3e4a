# The documentation site: `pip install -e '.[test]' && mkdocs build` (or `mkdocs serve`).
# Built by the tests: tests/test_docs.py runs `mkdocs build --strict` into a temporary directory
# (a warning fails the test), checks that the nav lists exactly the pages of docs/, and that
# docs/reference.md documents exactly survival_em.__all__ (mkdocstrings, from the docstrings).
site_name: survival-em
site_description: Exact computation on finite survival (PO)MDPs ("On Reward Function for Survival")
docs_dir: docs
theme:
  name: material
markdown_extensions:
  - tables
  - toc:
      permalink: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]                     # this checkout's survival_em, whatever is installed
          options:
            docstring_style: numpy       # numpydoc sections; :func: roles stay literal text
            docstring_section_style: list
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            members_order: source
nav:
  - Home: index.md
  - Checking the paper: verify.md
  - Solving one model: solve.md
  - Your own model: own-models.md
  - PRISM, JANI and DRN: storm.md
  - Two ways to write death: death.md
  - POMDPs: pomdp.md
  - Ground truth for RL agents: ground-truth.md
  - Sweeps on Dask: sweeps.md
  - The paper grid (spec): paper-grid.md
  - Public API: api.md
  - API reference: reference.md
  - Architecture: architecture.md
