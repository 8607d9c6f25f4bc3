site_name: hsc-cosim
site_description: SUMO co-simulation of haptic shared control against phantom traffic jams
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  *.py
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
            force_inspection: true
            show_source: false
            show_root_heading: true
            heading_level: 3
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
validation:
  links:
    anchors: warn
nav:
  - Home: index.md
  - Getting started: quickstart.md
  - The model: model.md
  - Reading the paper: reading-the-paper.md
  - Runs and their files: outputs.md
  - Studies: studies.md
  - Live pedals: live.md
  - Experiments with participants: experiment.md
  - Highways: highway.md
  - Your own SUMO scenario: networks.md
  - Your own controller: plugins.md
  - Learning a law: learning.md
  - Learning environments: gym.md
  - Reference:
      - Scenario reference: scenarios.md
      - Command reference: cli.md
      - Python API: api.md
      - Package reference: package.md
  - Evidence:
      - Fidelity: fidelity.md
      - Traffic calibration: calibration.md
      - Phantom waves: phantom_waves.md
      - Phantom controllers: phantom_controllers.md
      - Phantom study: phantom_study.md
      - Performance: performance.md
  - Development: development.md
  - Changelog: changelog.md
