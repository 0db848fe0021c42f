# Table of contents (Jupyter Book 1). List only files that exist; the test
# tests/test_notebooks_clean.py checks that every entry exists and that every
# notebook under book/ is listed. bootstrap.sh executes the notebooks in this order.
# Each chapter's exercise notebook (book/exercises/, otter-grader format) is a
# section of it; `uaf handout` builds the student versions and autograders.
format: jb-book
root: book/intro
chapters:
  - file: book/exercises/intro
  - file: book/simulated_g1
    sections:
      - file: book/exercises/simulated_g1
  - file: book/recording
    sections:
      - file: book/exercises/recording
  - file: book/sensor_masking
    sections:
      - file: book/exercises/sensor_masking
  - file: book/augmented_act
    sections:
      - file: book/exercises/augmented_act
  - file: book/evaluation
    sections:
      - file: book/exercises/evaluation
  - file: book/table_i
  - file: book/course_results
  - file: book/imitation_ceiling
  - file: book/hovering
  - file: book/mode_averaging
  - file: book/pressure_snr
  - file: book/guidelines
  - file: book/instructors
  - file: book/course_history
