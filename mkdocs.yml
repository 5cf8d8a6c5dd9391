site_name: uam
site_description: Speed advisories at an urban-air-mobility merging point (Santana 2023), with Gymnasium and PettingZoo environments
docs_dir: docs
# the griffe extension that turns the docstrings' Sphinx roles into links (not a page)
exclude_docs: |
  _ext/
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Environments:
      - uam/Merge-v0: envs/merge.md
      - uam/MergeStream-v0: envs/merge-stream.md
      - MergeParallelEnv: envs/parallel.md
      - Real dynamics: dynamics.md
      - Mixed airspace and BlueSky's types: vehicles.md
      - Flying in BlueSky: bluesky.md
  - Replays in the browser: replays.md
  - Controllers: controllers.md
  - Training: training.md
  - The paper's experiments and ours: experiments.md
  - Continuous operations and capacity:
      - Streams and capacity: continuous.md
      - Capacity tables: capacity.md
      - Capacity of three seeds: capacity_seeds.md
  - Performance: performance.md
  - Design:
      - Design: design.md
      - Layout: layout.md
  - API reference:
      - uam: api/uam.md
      - uam_baselines:
          - api/uam_baselines/index.md
          - controllers: api/uam_baselines/controllers.md
          - evaluation: api/uam_baselines/evaluation.md
          - learn: api/uam_baselines/learn.md
          - policies: api/uam_baselines/policies.md
          - report: api/uam_baselines/report.md
          - integrations: api/uam_baselines/integrations.md
      - uam_scripts: api/uam_scripts.md

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # the three packages live in ., baselines/ and scripts/ (pyproject.toml's packages.find)
          paths: [., baselines, scripts]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            heading_level: 2
            filters: ["!^_"]
            show_if_no_docstring: true
            extensions:
              - docs/_ext/griffe_roles.py
