site_name: etswarm
site_description: Event-triggered controller-observer runtime for networked robot teams
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks.py
  figures.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 3
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - From Python: guide/python.md
      - Every robot its own process: guide/launch.md
      - Realtime mode: guide/realtime.md
      - Real hosts: guide/hosts.md
      - Security and its threat model: guide/security.md
      - Network faults: guide/faults.md
      - Fault detection: guide/detection.md
      - Noise, seeds and ensembles: guide/noise.md
      - Sweeps: guide/sweeps.md
      - Your own trigger: guide/plugins.md
      - Robots that are not points: guide/robots.md
      - The shared medium: guide/channel.md
      - Big teams: guide/big-teams.md
      - The live view: guide/live-view.md
  - Reference:
      - Scenario keys: reference/scenario.md
      - Run folders: reference/run-folder.md
      - What the runtime rejects: reference/rejections.md
      - Python API: reference/api.md
      - Command line: reference/cli.md
  - How it is computed: how-it-is-computed.md
  - Architecture: architecture.md
  - Benchmarks: benchmarks.md
  - The thesis: thesis.md
