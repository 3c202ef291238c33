# The documentation site (docs/): `.venv/bin/mkdocs serve` to read it in a browser,
# `mkdocs build --strict` is checked by tests/test_docs.py (no broken page or anchor).
site_name: armtwin
site_description: The digital twin of a pick-and-place handling robot
docs_dir: docs
strict: true
theme:
  name: mkdocs  # MkDocs' own (no theme package to install or outlive)
markdown_extensions:
  - tables
  - toc:
      permalink: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Design: design.md
  - Contributing: contributing.md
  - Using it:
      - The robot: robot.md
      - The command line: cli.md
      - The server: server.md
      - The dashboard: dashboard.md
      - The cell: cell.md
      - Condition monitoring: health.md
      - Virtual time: virtual-time.md
      - The plant floor (OPC UA, PackML, MCAP): plant-floor.md
  - How it works:
      - The link and the emulator: link.md
      - The synchroniser: sync.md
      - Reliability: reliability.md
  - Benchmarks: benchmarks.md
  - Changelog: changelog.md
