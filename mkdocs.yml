site_name: autorl-gym
site_description: SEARL (Sample-Efficient Automated Deep RL) as a Gymnasium meta-environment
docs_dir: docs

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

nav:
  - Overview: index.md
  - The meta-environment: meta-environment.md
  - Controllers: controllers.md
  - TD3, SAC, DDPG, Rainbow-DQN and the deviations: algorithms.md
  - Methods, ablations, the fair protocol: methods.md
  - Scaling out on Ray: ray.md
  - Outputs of a run: outputs.md
  - Reliability: reliability.md
  - Speed: speed.md
  - Configuration reference: configuration.md
  - Developer guide: developer.md
  - API reference: api.md

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

validation:
  links:
    anchors: warn
