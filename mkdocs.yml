# The documentation site: `mkdocs serve` to preview, `mkdocs build --strict` as CI does
# (tests/test_docs.py builds it, runs the tutorials and opens the pages in headless Chromium).
site_name: terl-wrappers
site_description: Trajectory Entropy Reinforcement Learning (TERL) for any Gymnasium environment
docs_dir: docs
# Relative links between pages: the built site works from any folder and from file://.
use_directory_urls: false

# docs/hooks/ is code for the build, not a page.
exclude_docs: |
  hooks/

hooks:
  # Publishes benchmarks/results/ (the numbers' single source) and the local MathJax in the site.
  - docs/hooks/site_files.py

watch:
  - terl_wrappers
  - benchmarks/results

validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  # No web fonts: the site must render offline (the render check has no network).
  font: false
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - toc.follow
    - search.highlight
    - search.suggest
    - content.code.copy
  palette:
    - scheme: default
      primary: red
      accent: red
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      primary: red
      accent: red
      toggle:
        icon: material/brightness-4
        name: Light mode

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/hooks/griffe_markup.py:DocstringMarkup
            docstring_style: google
            show_root_heading: true
            show_root_full_path: true
            show_source: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
            # The TERL wrappers' shared controls live in one mixin (scoring.ScorerControls); the
            # physics and fault perturbations' in their private bases.
            inherited_members: [alpha, target_bits, model, frozen, freeze, unfreeze,
              relabel_bonus, save, load, scale, applied, restore, reapply, reset, close,
              probability, steps, per_entry]
            show_submodules: false
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight:
      anchor_linenums: true
  - pymdownx.inlinehilite
  - pymdownx.arithmatex:
      generic: true

extra_javascript:
  - javascripts/mathjax.js
  # Served from the django-static-mathjax package by the hook, not from a CDN.
  - assets/mathjax/tex-mml-chtml.js

nav:
  - Home: index.md
  - Getting started: getting_started.md
  - Concepts:
      - Trajectory entropy: concepts.md
      - Implementation details: implementation_details.md
  - Tutorials:
      - Wrap any Gymnasium env: tutorials/wrap_an_env.md
      - Train TERL with sac_terl.py: tutorials/train_sac_terl.md
      - Compare with SAC, LZ-SAC and RPC: tutorials/baselines.md
      - Robustness of a saved policy: tutorials/robustness.md
      - Compressibility: tutorials/compressibility.md
      - Stable-Baselines3: tutorials/stable_baselines3.md
      - Vector environments: tutorials/vectorized.md
      - PPO, and where the wrapper goes: tutorials/ppo.md
      - Your own agent (SB3 or any callable): tutorials/any_policy.md
      - The H1 walk task: tutorials/h1_walk.md
      - Sweeps, locally and on Ray: tutorials/sweeps.md
  - Guides:
      - Analysing runs (the terl command): analysis.md
  - Perturbations:
      - perturbations/index.md
      - Physics changes: perturbations/physics.md
      - Pushes: perturbations/pushes.md
      - Action faults: perturbations/action_faults.md
      - Observation faults: perturbations/observation_faults.md
  - API reference:
      - reference/index.md
      - Wrappers: reference/wrappers.md
      - Entropy model: reference/entropy_model.md
      - Environments: reference/envs.md
      - Analysis: reference/analysis.md
      - SAC core: reference/rl.md
      - Sweeps: reference/experiments.md
      - Integrations: reference/integrations.md
      - Command line: reference/cli.md
  - Results:
      - results.md
      - The walker study: results/study_walker.md
      - The confirmatory walker study: results/study_walker_confirm.md
      # The hook turns this entry into a section with one page per benchmarks/results/*.md.
      - Benchmarks: results/benchmarks/index.md
