# The docs site: `make docs` (mkdocs build --strict into site/). Builds offline: no web fonts, no
# plugin that fetches anything; the API reference and the repository files the pages link to are
# added by the hooks in docs/_hooks/.
site_name: swarmtrack
site_description: Detect, identify and track every drone of a swarm in 3D, in real time, from a stereo camera.
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  font: false  # Material would load Google Fonts; the system's fonts serve offline
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

hooks:
  - docs/_hooks/openapi.py
  - docs/_hooks/repo_files.py

exclude_docs: |
  *.py
  __pycache__/

not_in_nav: |
  repo/

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format

nav:
  - Getting started: index.md
  - Architecture: architecture.md
  - Configuration: configuration.md
  - Deployment:
      - Compose, hosts, Kubernetes: deployment.md
      - History in PostgreSQL: history-postgresql.md
  - The API: api.md
  - Real cameras and recorded data: cameras.md
  - Viewers and ROS 2: viewers.md
  - Several rigs: fusion.md
  - HD cameras and big swarms: hd.md
  - Evaluation and results:
      - Results: results.md
      - Evaluation: evaluation.md
      - Tuning the tracker: tuning-tracker.md
      - Tuning the classical detector: tuning-classical.md
  - The detector model:
      - The shipped model: detector.md
      - Training: repo/training/README.md
  - Troubleshooting: troubleshooting.md
  - Changelog: repo/CHANGELOG.md
