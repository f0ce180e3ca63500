#!/usr/bin/env bash
# Prints the path of a Python interpreter that has the official `openai` package, creating a
# virtual environment for it on first use. The `serve_openai` tests run their client code with
# it; CI calls this up front so a missing python3-venv fails the run at once.
#
#   PY=$(scripts/openai-python.sh) && "$PY" -c 'import openai; print(openai.__version__)'
#
# Cache: $OPENAI_VENV_CACHE (default ${XDG_CACHE_HOME:-~/.cache}/retask/openai-venv), outside
# the clone, one venv per pinned version. Concurrent runs wait on a lock. Progress goes to
# stderr; stdout carries only the path.
set -euo pipefail

version="${OPENAI_PYTHON_VERSION:-3.69.1}"
cache="${OPENAI_VENV_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/retask/openai-venv}"
venv="$cache/$version"
log() { echo "openai-python.sh: $*" >&2; }
die() { log "error: $*"; exit 1; }

ready() { [ -f "$venv/.complete" ] && "$venv/bin/python" -c 'import openai' >/dev/null 2>&1; }
if ready; then
  echo "$venv/bin/python"
  exit 0
fi
mkdir -p "$cache"
exec 9>"$cache/.lock"
command -v flock >/dev/null 2>&1 && flock 9
if ready; then
  echo "$venv/bin/python"
  exit 0
fi
command -v python3 >/dev/null 2>&1 || die "python3 is missing (Debian: apt-get install -y python3-venv)"
log "creating $venv with openai==$version from PyPI"
rm -rf "$venv"
python3 -m venv "$venv" >&2 || die "python3 -m venv failed (Debian: apt-get install -y python3-venv)"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check "openai==$version" >&2 \
  || die "pip could not install openai==$version (no network to PyPI?)"
touch "$venv/.complete"
echo "$venv/bin/python"
