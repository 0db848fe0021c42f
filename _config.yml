# Jupyter Book 1 configuration (jupyter-book>=1.0.4,<2; Jupyter Book 2 ignores this file).
# Build: `bash scripts/bootstrap.sh book` (see README.md). A plain
# `jupyter-book build -W -n --keep-going .` from the repository root also works.
title: "Active stereo vs. many sensors: ACT on a simulated Unitree G1"
author: The uaf_mini authors
copyright: "2026"
logo: ""
only_build_toc_files: true
exclude_patterns:
  - _build
  - .venv
  - "*.egg-info"
  - .git
  - .ci
  - .pytest_cache
  - data
  - runs
  - outputs
  - scripts
  - tests
  - uaf_mini
  - README.md
  - environment.md
  - "**.ipynb_checkpoints"

execute:
  # `force` re-executes every notebook on every build: a notebook's outputs depend
  # on UAF_SCALE and on the library code under uaf_mini/, neither of which the
  # `cache` mode sees (it keys on the notebook's code cells only), so a cached
  # output could silently show another scale or stale library behaviour.
  # (bootstrap.sh executes the notebooks once with nbmake and builds a copy of
  # this config with `off`; these settings apply to a direct jupyter-book build.)
  execute_notebooks: force
  timeout: 900          # seconds per cell; a notebook may raise it in its metadata
  allow_errors: false
  stderr_output: show
  run_in_temp: false    # notebooks run in book/, so ../data is the repo's data/

bibtex_bibfiles:
  - references.bib

sphinx:
  # MathJax from the local install (jupyter-server-mathjax), so that math renders offline
  local_extensions:
    sphinx_mathjax: book/_ext
  config:
    nb_execution_raise_on_error: true   # a failing cell fails the build (not just a warning)
    nb_execution_show_tb: true
    bibtex_reference_style: author_year
    html_show_copyright: false
    html_show_sphinx: false

html:
  use_repository_button: false
  use_issues_button: false
  use_edit_page_button: false
  home_page_in_navbar: true

launch_buttons:
  notebook_interface: classic
  binderhub_url: ""
  colab_url: ""
  thebe: false

parse:
  myst_enable_extensions:
    - dollarmath
    - amsmath
    - colon_fence
    - deflist
