# The docs site: `mkdocs build --strict` (CI runs it; see README's test command), `mkdocs serve` to read it locally.
site_name: Bushwhack
site_description: Risk-aware off-road navigation with a learned speed distribution map
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: material
  features: [navigation.sections, navigation.top, content.code.copy, search.highlight]
markdown_extensions:
  - admonition
  - tables
  - toc: {permalink: true}
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format
validation:
  nav: {omitted_files: warn, not_found: warn, absolute_links: warn}
  links: {not_found: warn, anchors: warn, unrecognized_links: warn}
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts:
      - Design (architecture, data flow): concepts/design.md
      - The modules: concepts/modules.md
      - The runtime: concepts/runtime.md
      - Beyond the paper (online β, OOD): concepts/beyond-the-paper.md
      - Perception (what the robot sees): perception.md
      - The speed model (evaluation, families): speed-model.md
  - Tutorials:
      - Live run + Foxglove: tutorials/live-foxglove.md
      - Record, replay, counterfactual, re-run: tutorials/record-replay.md
      - Swap a running module: tutorials/swap.md
      - Train from a ROS 2 bag: tutorials/train-from-ros-bag.md
      - The navigation benchmark: tutorials/benchmark.md
      - Statistics of the benchmark: statistics.md
      - Security: tutorials/security.md
      - Many trials and Ray: tutorials/ray.md
      - Several machines: tutorials/multi-machine.md
      - Long missions: long-missions.md
      - Robustness (untrusted input): robustness.md
  - Reference:
      - Command line: reference/cli.md
      - Parameters: reference/parameters.md
      - Topics: reference/topics.md
      - Launch files: reference/launch-format.md
  - Results:
      - results/index.md
      - Component benchmarks: results/benchmarks.md
      - Navigation β sweep: results/navigation.md
      - Ablation: results/ablation.md
      - Throughput: results/throughput.md
      - State estimation: results/estimation.md
      - Grid world: results/gridworld.md
      - Online β and OOD: results/online-beta.md
  - Development: development.md
