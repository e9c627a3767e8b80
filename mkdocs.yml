site_name: ask4help
site_description: Learn when a frozen embodied agent should ask an expert for help (Ask4Help, NeurIPS 2022).
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.highlight
  palette:
    primary: indigo

exclude_docs: |
  _hooks/
  results/improve/data/
  results/improve/round_*/asker/

not_in_nav: |
  results/improve/report.md
  results/improve/nh_loop/report.md
  results/improve_rearrangement_1m/report.md
  results/improve_rearrangement_2m_k4/report.md
  results/improve_rearrangement_2m_k4_thr/report.md
  results/improve_rearrangement_2m_onpolicy/report.md
  results/report.md
  results_rearrangement/report.md
  results_objectnav3d/report.md

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

hooks:
  - docs/_hooks/cli_reference.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            heading_level: 3

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

nav:
  - Home: index.md
  - Concepts: concepts.md
  - Tasks:
      - tasks/index.md
      - ObjectNav: tasks/objectnav.md
      - Rearrangement: tasks/rearrangement.md
      - 3D ObjectNav: tasks/objectnav3d.md
  - Tutorial: tutorial.md
  - How-to:
      - Train (PPO, DD-PPO, torchrun): how-to/train.md
      - Resume a run: how-to/resume.md
      - Deploy by target: how-to/deploy.md
      - A person as the expert: how-to/human.md
      - Replays: how-to/replays.md
      - Learn from the help: how-to/improve.md
  - Internals:
      - Training internals: internals/training.md
      - Evaluation internals: internals/evaluation.md
  - Results:
      - task-results/index.md
      - ObjectNav: task-results/objectnav.md
      - Rearrangement: task-results/rearrangement.md
      - 3D ObjectNav: task-results/objectnav3d.md
      - Learning from the help: task-results/improve.md
      - Shipped checkpoints: checkpoints.md
  - Benchmarks: benchmarks.md
  - Findings:
      - findings/index.md
      - Rewards and recipes: findings/rewards.md
      - Deployment and calibration: findings/deployment.md
      - The oracle gap: findings/oracle-gap.md
      - The 3D agent: findings/objectnav3d-agent.md
      - Rearrangement: findings/rearrangement.md
      - Training speed: findings/training-speed.md
      - Learning from the help: findings/learning-from-help.md
      - Known limitations: findings/limitations.md
  - Reference:
      - API: reference/api.md
      - CLI: reference/cli.md
  - Changelog: changelog.md
