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
  - pymdownx.arithmatex:
      generic: true
  # the generated result tables (docs/generated/, `python -m jaxcave._docs`)
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

plugins:
  - search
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
  - Performance: performance.md
  - Data: data.md
  - Input formats: formats.md
  - Reliability: reliability.md
  - API reference: api.md
