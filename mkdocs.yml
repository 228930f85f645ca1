site_name: quadjax
site_description: A differentiable, batched quadrotor simulator in JAX
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Conventions: conventions.md
  - Physics: physics.md
  - System identification:
      - "Fit my flight log": sysid-howto.md
      - Reference: sysid.md
      - "IMU-only flights (ARPL)": arpl.md
      - "Which parameters predict a flight": evaluate.md
      - "Motion-capture flights (NanoBench)": nanobench.md
      - "Which flight to fly": design.md
      - "Which propeller is damaged": diagnose.md
      - "What the uncertainty means for a flight": uncertainty.md
  - Trajectory optimisation: trajopt.md
  - Reinforcement learning: rl.md
  - Performance and benchmarks: performance.md
  - What the tests check: testing.md
  - API:
      - Overview: api.md
      - Core: reference/core.md
      - Control: reference/control.md
      - Trajectory optimisation: reference/trajopt.md
      - System identification: reference/sysid.md
      - Environments: reference/envs.md
      - CPU performance: reference/xla_cpu.md
  - Layout of the code: development.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: false
            merge_init_into_class: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
