# The documentation site: `mkdocs build --strict` (the `docs` extra installs MkDocs, Material and
# mkdocstrings). At the top level, where `mkdocs build` and `mkdocs serve` look for it by
# default (the MkDocs convention); the pages are in docs/.
# Offline: no web fonts and no plugin that downloads at build time (no social cards, no
# privacy plugin), so the site builds on a machine without internet and renders offline.
site_name: canarm
site_description: Rehearse an adaptive robot controller on CAN before you connect real drives
docs_dir: docs
strict: true
# Pages are NAME.html, not NAME/index.html: opened from files (site/index.html) every link goes
# to a page, not to a directory listing. (The search box needs a server: mkdocs serve.)
use_directory_urls: false
extra_css:
  - stylesheets/extra.css
theme:
  name: material
  font: false
  features:
    - navigation.sections
    # the page's table of contents in the left sidebar: the content column gets the right one's
    # width (the plan output, the key tables and the YAML comments are ~120 characters wide)
    - toc.integrate
    - navigation.top
    - navigation.footer
    - search.highlight
    - content.code.copy
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 3
            members_order: source
            docstring_style: sphinx
            show_signature_annotations: true
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - md_in_html
  - toc: {permalink: true}
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details
# Broken links, anchors and pages left out of the nav fail `mkdocs build --strict`.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Scenarios: scenarios.md
  - Command line: cli.md
  - From rehearsal to real drives:
      - real-drives.md
      - Drive units: drive-units.md
      - CANopen behaviour: canopen-behaviour.md
      - Power-up: power-up.md
      - Torque limits: torque-limits.md
  - Real time and HIL:
      - realtime.md
      - The timing report: realtime-timing.md
  - Analyse a real bus: analyze.md
  - Identify the arm: identify.md
  - URDF arms: urdf.md
  - Safety and faults: safety.md
  - Sweeps and Dask: sweeps.md
  - Performance: performance.md
  - Architecture: architecture.md
  - The paper: paper.md
  - Python API: api.md
  - Development: development.md
