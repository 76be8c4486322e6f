# The docs site: `mkdocs serve` (live preview) or `mkdocs build --strict` (into site/; CI runs it).
# Install with: pip install -c constraints.txt -e ".[docs]". The env, scenario, leaderboard, home and
# API pages are generated from the code by the hook cc_rl/docs_site.py, which also sets the navigation.
site_name: cc_rl
site_description: An open Gymnasium benchmark for safe control of a tendon-driven continuum arm.
docs_dir: docs
site_dir: site
strict: true
hooks:
  - cc_rl/docs_site.py
theme:
  name: material
  font: false  # no Google Fonts: the site works offline
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
  palette:
    - scheme: default
markdown_extensions:
  - attr_list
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
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 2
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
