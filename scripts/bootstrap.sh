#!/usr/bin/env bash
# Set up everything and run one of the project's jobs.
#
#   bash scripts/bootstrap.sh book   # build the executed book -> _build/html/index.html
#   bash scripts/bootstrap.sh test   # every test: unit tests, every notebook, strict book build
#   bash scripts/bootstrap.sh env    # only set up .venv (and the system packages)
#
# Works on a fresh Debian 12 machine: it finds a Python 3.12 interpreter, creates
# .venv in the repository (reused while pyproject.toml is unchanged), installs
# the project with its book and test extras, installs the Debian packages for
# headless rendering when run as root (otherwise it prints the apt-get line and
# stops), and picks MUJOCO_GL (egl, else osmesa) by a quick rendering probe.
#
# Environment knobs (all optional):
#   UAF_SCALE         smoke | course | paper. Both `test` and `book` default to smoke;
#                     `UAF_SCALE=course` builds the course-scale book (long).
#   UAF_PYTHON        a Python 3.12 interpreter to use instead of searching for one.
#   UAF_VENV          where the virtual environment lives (default: <repo>/.venv).
#   UAF_CELL_TIMEOUT  seconds per notebook cell (default: 900 smoke, 3600 course, none paper).
#   UAF_TEST_WORKERS  pytest-xdist workers for the unit tests (default: 2; 0 runs them in this process).
#   UAF_PYTEST_ARGS   extra arguments for the unit-test run (e.g. "-x").
#   MUJOCO_GL         egl or osmesa; a preset value is tried first.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

# Sourced (`source scripts/bootstrap.sh`), the script only defines its functions (tests/test_bootstrap.py).
SOURCED=0
[[ "${BASH_SOURCE[0]}" != "$0" ]] && SOURCED=1
MODE="${1:-}"
if [[ $SOURCED == 0 ]]; then
  case "$MODE" in
    book | test | env) ;;
    *)
      echo "usage: bash scripts/bootstrap.sh {book|test|env}" >&2
      echo "  book  build the executed book (HTML under _build/html)" >&2
      echo "  test  run every test: pytest tests, every notebook (nbmake), the strict book build" >&2
      echo "  env   only create/refresh the virtual environment" >&2
      exit 2
      ;;
  esac
fi

VENV="${UAF_VENV:-$ROOT/.venv}"
# EGL/OSMesa for headless MuJoCo rendering; FFmpeg's shared libraries so that
# torchcodec (lerobot's video decoder) loads instead of printing ~100 lines of errors.
APT_PACKAGES=(libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6
  libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4)

say() { printf '\n==> %s\n' "$*"; }
die() { printf '\nerror: %s\n' "$*" >&2; exit 1; }

# --------------------------------------------------------------------------- python
is_py312() {  # prints the real executable of a working Python 3.12, or fails
  "$1" -c 'import sys, venv, ensurepip; assert sys.version_info[:2] == (3, 12); print(sys.executable)' 2>/dev/null
}

find_python() {
  local cand exe root v
  if [[ -n "${UAF_PYTHON:-}" ]]; then
    is_py312 "$UAF_PYTHON" || die "UAF_PYTHON=$UAF_PYTHON is not a working Python 3.12 with venv."
    return
  fi
  # 1. On PATH (a pyenv shim only answers when a 3.12 is selected, so test it by running it).
  for cand in python3.12 python3; do
    if command -v "$cand" >/dev/null 2>&1 && exe="$(is_py312 "$cand")"; then
      echo "$exe"; return
    fi
  done
  # 2. pyenv: the newest installed 3.12.x.
  if command -v pyenv >/dev/null 2>&1; then
    root="$(pyenv root 2>/dev/null || true)"
    for v in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.12(\.[0-9]+)?$' | sort -t. -k3,3nr); do
      if exe="$(PYENV_VERSION="$v" is_py312 "$root/versions/$v/bin/python3.12")"; then
        echo "$exe"; return
      fi
    done
  fi
  # 3. Usual install locations.
  for cand in "${PYENV_ROOT:-$HOME/.pyenv}"/versions/3.12*/bin/python3.12 \
      /usr/local/bin/python3.12 /usr/bin/python3.12 /opt/python*/bin/python3.12; do
    if [[ -x "$cand" ]] && exe="$(is_py312 "$cand")"; then
      echo "$exe"; return
    fi
  done
  return 1
}

no_python() {
  cat >&2 <<'EOF'

error: no Python 3.12 interpreter found (looked on PATH, in pyenv and in
~/.pyenv/versions/3.12*, /usr/local/bin, /usr/bin).

Debian 12 ships Python 3.11 only. Install Python 3.12 with pyenv, for example:

  apt-get install -y build-essential curl git libssl-dev zlib1g-dev libbz2-dev \
      libreadline-dev libsqlite3-dev libncursesw5-dev xz-utils tk-dev libxml2-dev \
      libxmlsec1-dev libffi-dev liblzma-dev
  # install pyenv as its README describes, then:
  pyenv install 3.12

or point this script at an interpreter you have:  UAF_PYTHON=/path/to/python3.12
EOF
  exit 1
}

# --------------------------------------------------------------------------- system packages
ensure_system_packages() {
  local missing=() p
  for p in "${APT_PACKAGES[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
      missing+=("$p")
    fi
  done
  [[ ${#missing[@]} -eq 0 ]] && return
  if ! command -v apt-get >/dev/null 2>&1; then
    echo "warning: no apt-get; make sure these (or your system's equivalents) are installed: ${missing[*]}" >&2
    return
  fi
  if [[ "$(id -u)" -ne 0 ]]; then
    cat >&2 <<EOF

error: headless rendering needs system packages that are missing: ${missing[*]}
Install them as root, then run this command again:

  sudo apt-get update && sudo apt-get install -y --no-install-recommends ${missing[*]}
EOF
    exit 1
  fi
  say "Installing system packages for headless rendering: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q
  apt-get install -y -q --no-install-recommends "${missing[@]}"
}

# --------------------------------------------------------------------------- venv
ensure_venv() {
  local stamp="$VENV/.uaf-bootstrap-stamp" want py
  # The stamp holds a hash of pyproject.toml, so an unchanged project skips pip entirely.
  want="$(sha256sum pyproject.toml | cut -d' ' -f1) extras=book,test"
  if [[ -x "$VENV/bin/python" && -f "$stamp" && "$(cat "$stamp")" == "$want" ]] \
      && "$VENV/bin/python" -c 'import uaf_mini' >/dev/null 2>&1; then
    say "Reusing $VENV (pyproject.toml unchanged)"
    return
  fi
  py="$(find_python)" || no_python
  say "Python 3.12: $py"
  if [[ ! -x "$VENV/bin/python" ]] || ! is_py312 "$VENV/bin/python" >/dev/null; then
    say "Creating virtual environment $VENV"
    rm -rf "$VENV"
    "$py" -m venv "$VENV"
  fi
  say "Installing the project into $VENV (first time: several minutes; torch is a large download)"
  export PIP_DISABLE_PIP_VERSION_CHECK=1
  "$VENV/bin/python" -m pip install -e ".[book,test]"
  echo "$want" >"$stamp"
}

# --------------------------------------------------------------------------- rendering backend
probe_gl() {  # renders one small frame offscreen with the given MUJOCO_GL
  MUJOCO_GL="$1" PYOPENGL_PLATFORM="$1" "$VENV/bin/python" - >/dev/null 2>&1 <<'EOF'
import mujoco
m = mujoco.MjModel.from_xml_string(
    '<mujoco><worldbody><light pos="0 0 1"/><geom type="sphere" size=".1"/></worldbody></mujoco>')
d = mujoco.MjData(m)
mujoco.mj_forward(m, d)
with mujoco.Renderer(m, 16, 16) as r:
    r.update_scene(d)
    assert r.render().shape == (16, 16, 3)
EOF
}

choose_gl() {
  local b
  for b in ${MUJOCO_GL:-} egl osmesa; do
    if probe_gl "$b"; then
      export MUJOCO_GL="$b" PYOPENGL_PLATFORM="$b"
      say "MUJOCO_GL=$MUJOCO_GL (offscreen rendering works)"
      return
    fi
    echo "MUJOCO_GL=$b: offscreen rendering failed" >&2
  done
  die "no headless OpenGL backend works (tried egl and osmesa). Are ${APT_PACKAGES[*]} installed?"
}

# --------------------------------------------------------------------------- the book
toc_notebooks() {  # every .ipynb in _toc.yml, in reading order
  "$VENV/bin/python" - <<'EOF'
from pathlib import Path
import yaml

def walk(node):
    if isinstance(node, dict):
        for key in ("root", "file"):
            if key in node:
                yield node[key]
        for value in node.values():
            if isinstance(value, (list, dict)):
                yield from walk(value)
    elif isinstance(node, list):
        for item in node:
            yield from walk(item)

toc = yaml.safe_load(Path("_toc.yml").read_text())
for f in [toc.get("root")] + list(walk({k: v for k, v in toc.items() if k != "root"})):
    if f:
        path = Path(f) if f.endswith(".ipynb") else Path(f + ".ipynb")
        if path.exists():
            print(path)
EOF
}

build_book() {
  # Every notebook is executed exactly once. nbmake runs the notebooks of the toc,
  # in reading order, on a copy of the book sources in a temporary folder (nbmake
  # skips any path with a `_build` part, so not under _build/) and writes the
  # outputs into that copy (--overwrite); Jupyter Book then builds the HTML from
  # the executed copy with execution switched off. Why this way round: nbmake gives a clear
  # pytest report per notebook and a non-zero exit on any failing cell, and the
  # committed notebooks stay free of outputs. `jupyter-book build .` on its own
  # still works (the root _config.yml executes with `force`), it just is not the
  # path the scripts use.
  local timeout nbs=() f
  STAGE="$(mktemp -d "${TMPDIR:-/tmp}/uaf-book.XXXXXX")"
  trap 'rm -rf "$STAGE"' EXIT
  local stage="$STAGE"
  case "$UAF_SCALE" in
    smoke) timeout=900 ;; course) timeout=3600 ;; *) timeout=-1 ;;
  esac
  timeout="${UAF_CELL_TIMEOUT:-$timeout}"

  cp -r book "$stage/book"
  cp _toc.yml "$stage/"
  for f in *.bib; do [[ -e "$f" ]] && cp "$f" "$stage/"; done
  ln -s "$ROOT/data" "$stage/data"   # notebooks read and write ../data as in the repo
  "$VENV/bin/python" - "$stage" <<'EOF'
import sys
from pathlib import Path
import yaml
cfg = yaml.safe_load(Path("_config.yml").read_text())
cfg.setdefault("execute", {})["execute_notebooks"] = "off"  # already executed by nbmake
Path(sys.argv[1], "_config.yml").write_text(yaml.safe_dump(cfg, sort_keys=False))
EOF

  f="$(cd "$stage" && toc_notebooks)" || die "could not read the notebooks from _toc.yml"
  [[ -n "$f" ]] && mapfile -t nbs <<<"$f"
  if [[ ${#nbs[@]} -gt 0 ]]; then
    say "Executing ${#nbs[@]} notebook(s) with nbmake (UAF_SCALE=$UAF_SCALE, per-cell timeout ${timeout}s)"
    (cd "$stage" && "$VENV/bin/python" -m pytest -p no:cacheprovider --rootdir="$stage" \
        --nbmake --overwrite --nbmake-kernel=python3 --nbmake-timeout="$timeout" "${nbs[@]}")
  fi

  say "Building the book with warnings as errors"
  rm -rf "$ROOT/_build/html"
  "$VENV/bin/jupyter-book" build "$stage" --path-output "$ROOT" -W -n --keep-going
  # Math must render offline: MathJax comes from the local install (sphinx_mathjax).
  [[ -f "$ROOT/_build/html/_static/mathjax/MathJax.js" ]] || die "the book has no local MathJax copy"
  if grep -rlq --include=*.html "cdn.jsdelivr.net/npm/mathjax" "$ROOT/_build/html"; then
    die "a page of the book loads MathJax from a CDN"
  fi
}

# --------------------------------------------------------------------------- main
[[ $SOURCED == 1 ]] && return 0
ensure_system_packages
ensure_venv
export PATH="$VENV/bin:$PATH"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-2}"
# Idle OpenMP threads sleep instead of spinning: much faster when the CPU is shared.
export OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}"
choose_gl

case "$MODE" in
  env)
    say "Ready. Activate with:  source ${VENV#"$ROOT/"}/bin/activate"
    ;;
  test)
    export UAF_SCALE="${UAF_SCALE:-smoke}"
    say "Lint and format check (ruff): the library, tests, scripts and the book's notebooks"
    "$VENV/bin/ruff" check uaf_mini tests scripts book
    "$VENV/bin/ruff" format --check uaf_mini tests scripts book
    # Two pytest-xdist workers, one test file each at a time (module fixtures are built once):
    # the tests run on one torch thread each (tests/conftest.py), so two share 2 cores well.
    workers="${UAF_TEST_WORKERS:-2}"
    # First the unit tests, then those marked slow (the kill tests, the sharded recording, the sweep
    # on Ray, the handout and its graders): both always run here; `pytest -m "not slow"` is the quick
    # local run.
    say "Unit tests (UAF_SCALE=$UAF_SCALE, $workers workers; the slow ones follow)"
    # shellcheck disable=SC2086
    "$VENV/bin/python" -m pytest tests -m "not slow" -n "$workers" --dist loadfile --durations=20 \
      ${UAF_PYTEST_ARGS:-}
    say "Slow tests (marked slow: kill tests, sharded recording, the sweep, the handout and its graders)"
    # shellcheck disable=SC2086
    "$VENV/bin/python" -m pytest tests -m slow -n "$workers" --dist loadfile --durations=10 ${UAF_PYTEST_ARGS:-}
    build_book
    say "All tests passed (unit tests, notebooks, strict book build)."
    ;;
  book)
    # smoke by default: the chapters read the committed course-scale results
    # from data/; UAF_SCALE=course re-records and re-trains at course scale.
    export UAF_SCALE="${UAF_SCALE:-smoke}"
    build_book
    say "The book (UAF_SCALE=$UAF_SCALE) is at $ROOT/_build/html/index.html"
    ;;
esac
