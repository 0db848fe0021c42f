# Table of contents (Jupyter Book 1). List only files that exist; the test
# tests/test_notebooks_clean.py checks that every entry exists and that every
# notebook under book/ is listed. bootstrap.sh executes the notebooks in this order.
format: jb-book
root: book/intro
chapters:
  - file: book/simulated_g1
  - file: book/recording
  - file: book/sensor_masking
  - file: book/augmented_act
  - file: book/evaluation
