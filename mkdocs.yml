# The documentation as a site: `mkdocs build --strict` (the `docs` extra; CI builds it). Strict mode
# makes every warning an error, so a link to a missing page, file or heading fails the build.
site_name: diffforce
site_description: Differentiable simulator of robot force control on JAX, for tuning controller gains
docs_dir: docs
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
exclude_docs: |
  *.py
hooks:
  - docs/site_hooks.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - attr_list
  - pymdownx.superfences
nav:
  - Home: getting-started.md
  - Using diffforce:
      - Robots and URDF: robots.md
      - Scenario files: scenarios.md
      - Controllers: controllers.md
      - Deployed controllers: deployed.md
      - Tuning: tuning.md
      - Studies (sweeps, settling, stability): studies.md
      - Identification from logs: identify.md
      - The explorer: explorer.md
      - Command line: cli.md
      - Python API: python.md
      - Performance: performance.md
      - What reproduce computes: figures/summary.md
  - For developers:
      - Where things live: index.md
      - Specification: spec.md
      - Changelog: changelog.md
