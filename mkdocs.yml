# The documentation site: `mkdocs build --strict` (tests/test_docs.py runs it) or
# `mkdocs serve`. Sources in docs/; the perf tables and the results/ reports are
# read when the site is built (docs/hooks/site.py).
site_name: etc-jax
site_description: JAX-vectorised Monte Carlo benchmarks for event-triggered consensus of second-order multi-agent systems
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.highlight

hooks:
  - docs/hooks/site.py

exclude_docs: |
  hooks/

# A broken link, an anchor that does not exist, or a page that is not in the
# navigation is a warning, and `strict` makes every warning fail the build.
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

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # The docstrings are prose (no Args:/Returns: sections): rendered as markdown.
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: false
            show_labels: false
            members_order: source
            # A member without a docstring is left out; every public name has one
            # (tests/test_docs.py), so what is left out is implementation detail.
            show_if_no_docstring: false
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - Findings:
      - The paper's claims: results/paper/REPORT.md
      - The default sweep: results/default/REPORT.md
      - The Monte Carlo sweep: results/monte_carlo/REPORT.md
      - Imperfect channels: results/robustness/REPORT.md
      - ETC-Bench, quick scorecard: results/score/quick-given/REPORT.md
  - Tutorials:
      - The paper's example: tutorials/paper-example.md
      - Your own sweep: tutorials/your-sweep.md
      - Located events and Zeno flags: tutorials/located-events.md
      - Imperfect channels: tutorials/imperfect-channels.md
      - Your own mechanism, dynamics and topology: tutorials/your-own.md
  - Semantics:
      - The model: model.md
      - Simulations and results: semantics/simulate.md
      - Agents and graphs: semantics/agents-and-graphs.md
      - Located events: semantics/located-events.md
      - Imperfect channels: semantics/channels.md
      - Event log: semantics/event-log.md
      - Switching topologies: semantics/switching.md
      - Large networks: semantics/large-networks.md
      - Integration: integration.md
  - Guides:
      - Sweeps: guides/sweeps.md
      - Distributed sweeps: guides/distributed.md
      - Tuning: guides/tuning.md
      - Scoring a rule (ETC-Bench): benchmark.md
      - Paper reproduction: guides/paper.md
  - Reference:
      - Sweep configs: config.md
      - Sweep outputs: reference/sweep-outputs.md
      - Mechanisms: mechanisms.md
      - Modelling choices: reference/modelling-choices.md
      - API:
          - etc_jax: reference/api/etc_jax.md
          - etc_jax.mechanisms: reference/api/mechanisms.md
          - etc_jax.sweep: reference/api/sweep.md
  - Performance:
      - Measurements: performance.md
      - Located events against numba: performance-located.md
      - Execution: execution.md
  - Architecture: architecture.md
  - Development: development.md
