#!/usr/bin/env bash
# The results of the book's chapter "Course-scale results": the cells of the group `course` of the
# experiment registry (uaf_mini/experiments/registry.py, which lists every cell and the uaf commands
# that make it), made by `uaf sweep`. A cell already committed under data/course_eval/ with today's
# simulator fingerprint is skipped; every step resumes where it stopped, so the script can be run
# again after an interruption, or split over sessions (commit data/course_eval/<task> after each).
# One step runs at a time: on 2 cores two heavy jobs would halve each other.
#
#   bash scripts/course_results.sh              # every course cell (about 4.7 h on 2 cores)
#   bash scripts/course_results.sh cube_in_box  # one task's cells only
#   bash scripts/course_results.sh sort_cans
#
# `uaf sweep --cells course --dry-run` lists what would run, with the commands.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export UAF_SCALE=course OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}" MUJOCO_GL="${MUJOCO_GL:-egl}"
# the project's environment (bash scripts/bootstrap.sh env makes it)
[[ -x .venv/bin/uaf ]] && export PATH="$PWD/.venv/bin:$PATH"
command -v uaf >/dev/null || { echo "uaf not found: run bash scripts/bootstrap.sh env first" >&2; exit 1; }
task=()
case "${1:-}" in
  "") ;;
  cube_in_box | sort_cans) task=(--task "$1") ;;
  *) echo "usage: bash scripts/course_results.sh [cube_in_box | sort_cans]" >&2; exit 2 ;;
esac
exec uaf sweep --cells course --scale course --cpus-per-cell "$(nproc)" "${task[@]}"
