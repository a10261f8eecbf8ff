site_name: dubins_jax
site_description: Batched, jitted JAX rollouts of a constant-speed Dubins vehicle joining a loiter circle, and robustness studies of its controllers
docs_dir: docs
exclude_docs: |
  hooks.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - content.code.copy
    - search.suggest

hooks:
  - docs/hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences
  # The README holds the runnable snippets that the tests execute; pages include them from
  # there (`--8<-- "README.md:NAME"`), so each exists once.
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            # The code's docstrings give shapes in prose rather than a type per argument, and a
            # few sections do not parse as Google style; parse them leniently instead of failing.
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
              warnings: false

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts:
      - The model: concepts/model.md
      - Controllers: concepts/controllers.md
      - Planning: concepts/planning.md
      - Disturbances: concepts/disturbances.md
      - The z vector: concepts/latent.md
      - Metrics: concepts/metrics.md
  - Guides:
      - The Python API: guides/python-api.md
      - Your own controller: guides/own-controller.md
      - Studies and sweeps: guides/studies.md
      - Clusters and job arrays: guides/clusters.md
      - Rare failures: guides/rare-failures.md
      - Tuning gains: guides/tuning.md
      - Basin-of-capture maps: guides/basins.md
  - Reference:
      - Command line: reference/cli.md
      - Configuration: reference/configuration.md
      - Results files: reference/results.md
      - Reliability: reference/reliability.md
      - Python API:
          - reference/api/index.md
          - dynamics: reference/api/dynamics.md
          - frames: reference/api/frames.md
          - controllers: reference/api/controllers.md
          - reference: reference/api/reference.md
          - window_search: reference/api/window_search.md
          - disturbances: reference/api/disturbances.md
          - latent: reference/api/latent.md
          - closed_loop: reference/api/closed_loop.md
          - metrics: reference/api/metrics.md
          - planning: reference/api/planning.md
          - config: reference/api/config.md
          - study: reference/api/study.md
          - basins: reference/api/basins.md
          - results: reference/api/results.md
  - Findings:
      - Against the paper: findings/paper.md
      - The studies: findings/studies.md
      - Basins of capture: findings/basins.md
  - Benchmarks: benchmarks.md
  - Known limitations: limitations.md
