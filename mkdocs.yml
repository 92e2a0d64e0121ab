site_name: arenaloc
site_description: Real-time 2D localization of a small ground robot in a walled arena from an IMU and Time-of-Flight rangefinders
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
hooks:
  - docs/hooks/reference.py
exclude_docs: |
  hooks/
  data/
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - mkdocs-click
extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Your own robot: own-robot.md
  - Guides:
      - Results on the shared logs: results.md
      - The shared robot and its profile: profile.md
      - Measured rangefinders: rangefinders.md
      - Data formats and outputs: formats.md
      - ROS, MCAP, Foxglove and evo: robotics.md
      - Live localization: live.md
      - Live protocol: live_protocol.md
      - Offline smoothing: smoothing.md
      - Tuning: tuning.md
      - Simulation: simulation.md
      - Using it from Python: python.md
  - Reference:
      - Command line: reference/cli.md
      - Configuration: reference/config.md
  - The filter: filter.md
  - Benchmarks: benchmarks.md
  - Development: development.md
  - Changelog: changelog.md
validation:
  links:
    anchors: warn
    unrecognized_links: warn
