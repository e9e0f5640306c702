site_name: offboard-formation
site_description: >-
  Offboard formation planner service for quadrotors over MAVLink, with a bundled
  multi-vehicle PX4-like SITL
docs_dir: docs
# broken links and anchors between the pages are warnings, so --strict fails on them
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
    - search.highlight
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
  - pymdownx.highlight
# the docstrings' :class:`X` roles read as code on the API pages
hooks:
  - tools/mkdocs_hooks.py
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: false
            members_order: source
            filters: ["!^_"]
nav:
  - Home: index.md
  - User guide:
      - Missions: guide/missions.md
      - "sitl-sim": guide/sitl-sim.md
      - "offboard fly": guide/fly.md
      - "offboard agent": guide/agents.md
      - Planners: guide/planners.md
      - The safety layer: guide/safety.md
      - "offboard plan": guide/plan.md
      - "offboard replay": guide/replay.md
      - "offboard report": guide/report.md
      - Foxglove: guide/foxglove.md
      - "offboard evaluate": guide/evaluate.md
      - Autopilots it is tested against: guide/autopilots.md
  - Reference:
      - Flight log (the log contract): reference/flight-log.md
      - Mission files: reference/missions.md
      - Flavours: reference/flavours.md
      - Airframes: reference/airframes.md
      - Truth log: reference/truth-log.md
      - The agents' network: reference/agent-network.md
  - Design:
      - Architecture: design/architecture.md
  - Benchmarks: benchmarks.md
  - API:
      - offboard.domain: api/domain.md
      - offboard.planning.base: api/planning.base.md
      - offboard.planning.registry: api/planning.registry.md
      - offboard.planning.params: api/planning.params.md
      - offboard.mission: api/mission.md
      - offboard.safety.layer: api/safety.layer.md
      - offboard.planning.trajopt.planner: api/planning.trajopt.planner.md
