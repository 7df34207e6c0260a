site_name: totgc_jax
site_description: Time-optimal robot-arm trajectories under peak and continuous (RMS) actuator limits, in JAX
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

nav:
  - Home: index.md
  - Concepts:
      - The trajectory: trajectory.md
      - Limits: limits.md
      - Certification: certification.md
      - File formats: files.md
  - How it works:
      - Constraint model: constraint-model.md
      - Solver: solver.md
      - Gradients: gradients.md
  - Command line: cli.md
  - Many paths: cluster.md
  - Benchmarks: benchmarks.md
  - API reference:
      - api/index.md
      - Planning: api/planning.md
      - Robot: api/robot.md
      - Limits: api/limits.md
      - Trajectory: api/trajectory.md
      - Certification: api/certify.md
      - Gradients: api/diff.md
      - PyTorch: api/torch.md
      - Figures: api/plots.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
