# The documentation site: `pip install mkdocs-material && mkdocs build` (or `mkdocs serve`).
# Not built by the tests; tests/test_docs.py checks that the nav lists exactly the pages of docs/.
site_name: survival-em
site_description: Exact computation on finite survival (PO)MDPs ("On Reward Function for Survival")
docs_dir: docs
theme:
  name: material
markdown_extensions:
  - tables
  - toc:
      permalink: true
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
  - Architecture: architecture.md
