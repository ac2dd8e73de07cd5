site_name: ampc
site_description: Adaptive and robust model predictive control of uncertain systems
docs_dir: docs
site_dir: site
strict: true
# The hook is build code, not a page.
exclude_docs: |
  hooks/
hooks:
  - docs/hooks/rst_roles.py
  # TeX -> MathML at build time: the equations show offline, no script is loaded.
  - docs/hooks/math_mathml.py

# Broken links, unknown anchors and pages missing from the nav fail the strict build.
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
    - search.suggest

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: false
            separate_signature: true
            merge_init_into_class: true
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guide:
      - Your own system: guide/own-system.md
      - Sets and invariant sets: guide/sets.md
      - Estimators: guide/estimators.md
      - Controllers exported to C: guide/export.md
      - "Results: figures and tables": guide/plots.md
  - Controllers:
      - Overview and comparison: controllers/index.md
      - Nominal MPC: controllers/nominal.md
      - Tube MPC (Ch. 3): controllers/tube.md
      - Min-max and self-triggered MPC (Ch. 4): controllers/minmax.md
      - Lipschitz robust NMPC (Ch. 5): controllers/lipschitz.md
      - Adaptive learning MPC (Ch. 6): controllers/almpc.md
  - Experiments and reports: guide/experiments.md
  - Campaigns on a Dask cluster: guide/campaigns.md
  - Configuration files: config.md
  - Reproduction notes: reproduction.md
  - Architecture: architecture.md
  - API reference:
      - ampc.sets: api/sets.md
      - ampc.invariance: api/invariance.md
      - ampc.lmi: api/lmi.md
      - ampc.models: api/models.md
      - ampc.estimation: api/estimation.md
      - ampc.control: api/control.md
      - ampc.control.ocp: api/control_ocp.md
      - ampc.control.export: api/control_export.md
      - ampc.control.tube.design: api/control_tube_design.md
      - ampc.control.minmax_design: api/control_minmax_design.md
      - ampc.control.lipschitz_nmpc: api/control_lipschitz_nmpc.md
      - ampc.control.conditions: api/control_conditions.md
      - ampc.control.almpc_design: api/control_almpc_design.md
      - ampc.sim: api/sim.md
      - ampc.sim.metrics: api/sim_metrics.md
      - ampc.plots: api/plots.md
      - ampc.experiments: api/experiments.md
      - ampc.experiments.results: api/experiments_results.md
      - ampc.experiments.report: api/experiments_report.md
      - ampc.experiments.document: api/experiments_document.md
      - ampc.experiments.campaign: api/experiments_campaign.md
      - ampc.experiments.config: api/experiments_config.md
      - ampc.experiments.user_config: api/experiments_user_config.md
      - ampc.errors: api/errors.md
