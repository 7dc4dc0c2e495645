site_name: jaxcave
site_description: Differentiable gravity flow, stress and fragmentation models for block-caving mines, in JAX.
docs_dir: docs
site_dir: site
strict: true
# included into the pages (pymdownx.snippets), not pages of their own
exclude_docs: |
  generated/

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    - scheme: default
      primary: brown

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - attr_list
  - md_in_html
  # equations: $...$ and $$...$$ in the Markdown become .arithmatex elements that
  # the vendored KaTeX typesets (docs/javascripts/katex/README.md: version, licence)
  - pymdownx.arithmatex:
      generic: true
  # the generated result tables (docs/generated/, `python -m jaxcave._docs`)
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true

extra_css:
  - javascripts/katex/katex.min.css
  - stylesheets/extra.css

extra_javascript:
  - javascripts/katex/katex.min.js
  - javascripts/katex/contrib/auto-render.min.js
  - javascripts/katex-render.js

# the notebooks of notebooks/ as executed pages (docs/hooks/notebooks.py); the hook
# writes the executed copies to docs/notebooks/ (not committed) and fits the nav's
# notebook entries to the notebooks present
hooks:
  - docs/hooks/notebooks.py

exclude_docs: |
  hooks/
  javascripts/katex/README.md

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

plugins:
  - search
  # renders the executed copies; never executes (the hook does, with a cache)
  - mkdocs-jupyter:
      include: ["notebooks/*.ipynb"]
      execute: false
      include_source: true
      ignore_h1_titles: true
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # types live in the signatures (and jaxtyping), not the docstrings
              warn_missing_types: false
              # "rtol, atol: ..." (one entry for several arguments) is used in
              # jaxcave.calibration and is clear to a reader
              warn_unknown_params: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            heading_level: 3
            show_signature_annotations: false
            separate_signature: true
            filters: public

nav:
  - Home: index.md
  - Guided paths:
      - Your mine in ten minutes: notebooks/your_mine.ipynb
      - Calibrate a model by gradients:
          - The path: calibrate-by-gradients.md
          - 1. Stress by jax.grad: notebooks/calibrate_stress.ipynb
          - 2. Flow by expected_grad: notebooks/calibrate_flow.ipynb
          - 3. Ensembles by vmap: notebooks/flow_ensemble.ipynb
  - Getting started: getting-started.md
  - Command line and scenario files: cli.md
  - How the runner is built: runner.md
  - Models:
      - Stress: stress.md
      - Comminution: comminution.md
      - Gravity flow: flow.md
      - The cave over time: cave.md
      - Coupled flow: coupled.md
      - Fragmentation during flow: fragmentation_during_flow.md
      - Planning relations and draw control: planning.md
  - Calibration: calibration.md
  # executed notebooks (docs/hooks/notebooks.py): an entry whose notebook is absent
  # is dropped, and a notebook in notebooks/ that is listed nowhere is added here
  - Notebooks:
      - BCCM calibration: notebooks/calibrate_bccm.ipynb
      - Travel-distance breakage: notebooks/travel_distance.ipynb
      - Fines migration: notebooks/fines_migration.ipynb
  - Performance: performance.md
  - Data: data.md
  - Input formats: formats.md
  - Reliability: reliability.md
  - API reference:
      - Overview: api.md
      - Stress: api/stress.md
      - Comminution: api/comminution.md
      - Gravity flow: api/flow.md
      - Coupled flow: api/coupled.md
      - Calibration: api/calibration.md
      - Planning: api/planning.md
      - Scenario runs and files: api/io.md
      - Data: api/data.md
