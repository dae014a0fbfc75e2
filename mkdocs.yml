site_name: adhesive_shell
site_description: Adhesion-induced buckling of thin elastic spherical shells, in JAX
docs_dir: docs

theme:
  name: material
  palette:
    - media: "(prefers-color-scheme: light)"
      scheme: default
      primary: indigo
      accent: teal
      toggle:
        icon: material/weather-night
        name: Dark mode
    - media: "(prefers-color-scheme: dark)"
      scheme: slate
      primary: indigo
      accent: teal
      toggle:
        icon: material/weather-sunny
        name: Light mode
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - navigation.footer
    - toc.follow
    - search.suggest
    - search.highlight
    - content.code.copy

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - footnotes
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true

extra_javascript:
  - javascripts/mathjax.js
  # Referenced by the pages, fetched by the reader's browser, never by the build.
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            extensions:
              - docs/hooks/sphinx_roles.py:SphinxRoles
            # Types are stated in the prose (units, shapes), not in annotations, and one Args
            # entry may describe several parameters ("seed, perturbation: ..."); malformed
            # sections still warn, and fail the strict build.
            docstring_options:
              warn_missing_types: false
              warn_unknown_params: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: false
            separate_signature: true
            members_order: source
            heading_level: 2
            merge_init_into_class: true
            filters: ["!^_"]
  - mkdocs-jupyter:
      execute: false
      include_source: true
      include: ["*.ipynb"]
      # No cache folder in the working tree; conversion of the five notebooks takes seconds.
      cache: false

# The committed outputs of `adhesive-shell reproduce` live in docs/results/; table.md there
# is pulled into paper.md (pymdownx.snippets), not a page of its own.
exclude_docs: |
  results/*.md
  hooks/

# Publishes studies/ and benchmarks/ reports and figures at the same paths in the site.
hooks:
  - docs/hooks/repository_files.py

nav:
  - Home: index.md
  - Install: install.md
  - Model: model.md
  - Reproducing the paper: paper.md
  - User guide:
      - Relaxing a shell: guide/relax.md
      - Phase diagrams and the transition: guide/phase-diagrams.md
      - Several processes and hosts: guide/distributed.md
      - Inverse fitting: guide/fitting.md
      - Stability and barriers: guide/stability.md
      - Scenes beyond the paper: guide/scenes.md
      - Speed and accuracy: guide/speed-accuracy.md
      - Extremes and bad input: guide/extremes.md
      - Command line and file formats: guide/cli.md
  - Design decisions: design.md
  - Findings: findings.md
  - Studies: studies.md
  - Notebooks:
      - 01 Quickstart: notebooks/01_quickstart.ipynb
      - 02 Phase diagram: notebooks/02_phase_diagram.ipynb
      - 03 Inverse fit: notebooks/03_inverse_fit.ipynb
      - 04 Speed and accuracy: notebooks/04_speed_accuracy.ipynb
      - 05 Stability: notebooks/05_stability.ipynb
  - API reference:
      - api/index.md
      - Top level: api/adhesive_shell.md
      - energy: api/energy.md
      - mesh: api/mesh.md
      - observables: api/observables.md
      - sweep: api/sweep.md
      - parallel: api/parallel.md
      - cache: api/cache.md
      - batching: api/batching.md
      - memory: api/memory.md
      - transition: api/transition.md
      - paper: api/paper.md
      - fitting: api/fitting.md
      - measurement: api/measurement.md
      - stability: api/stability.md
      - arclength: api/arclength.md
      - neb: api/neb.md
      - compress: api/compress.md
      - optim: api/optim.md
      - plot: api/plot.md
      - export: api/export.md

validation:
  anchors: warn
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
