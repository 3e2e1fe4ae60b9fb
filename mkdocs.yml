# The project's documentation: `mkdocs build --strict` (tests/test_docs.py runs it in CI).
site_name: forcectl
site_description: Hybrid force/position control with a nonlinear velocity observer, simulated on real robot models
docs_dir: docs
site_dir: site
strict: true
# pages open from disk (file://): one .html file per page, no code highlighter from a CDN
use_directory_urls: false
theme:
  name: readthedocs
  navigation_depth: 3
  highlightjs: false
# generated pages: docs/hooks.py replaces <!-- forcectl:NAME --> markers with text built from the code
hooks:
  - docs/hooks.py
extra_css:
  - css/extra.css
exclude_docs: |
  hooks.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
  - attr_list
  # fenced code inside list items (the how-tos' numbered steps), highlighted at build time by Pygments
  - pymdownx.superfences
  - pymdownx.highlight:
      use_pygments: true
      noclasses: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            docstring_options:
              warnings: false
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
nav:
  - Home: index.md
  - The method: method.md
  - "Beyond the paper: extensions": extensions.md
  - "Beyond the paper: identification": identify.md
  - Scenario reference: scenario.md
  - The robot parameter file: robot.md
  - Studies at scale: sweeps.md
  - Deploying on a robot: deploy.md
  - CLI reference: cli.md
  - Python API: api.md
  - "A Franka robot (FR3)":
      - Overview: franka/index.md
      - "1. Network": franka/network.md
      - "2. The FCI": franka/fci.md
      - "3. Real-time kernel": franka/realtime.md
      - "4. First run at low gains": franka/first-run.md
      - "Without a robot: franka-sim": franka/franka-sim.md
  - How-tos:
      - My robot: howto/my-robot.md
      - My surface: howto/my-surface.md
      - Tune the gains: howto/tune-gains.md
      - Compare controllers: howto/compare.md
      - Read a report: howto/read-a-report.md
