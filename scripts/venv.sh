#!/usr/bin/env bash
# Makes sure DIR (default .venv) is a working Python virtual environment with pip, creating it
# with $PYTHON (default python3) -m venv. Where the interpreter cannot make one (Debian and
# Ubuntu ship the venv module in a separate package), it fails at once naming the package to
# install: `make demo` and `make venv` run it before any long build or download.
set -euo pipefail
venv=${1:-.venv}
py=${PYTHON:-python3}
if [ -x "$venv/bin/python" ] && "$venv/bin/python" -m pip --version >/dev/null 2>&1; then
  exit 0
fi
if ! command -v "$py" >/dev/null 2>&1; then
  echo "cu: $py not found: install Python 3 >= 3.10 (Debian/Ubuntu: apt-get install python3 python3-venv), then rerun" >&2
  exit 2
fi
if [ -e "$venv" ] && [ ! -f "$venv/pyvenv.cfg" ]; then
  echo "cu: $venv exists but is not a virtual environment: move it away, then rerun" >&2
  exit 2
fi
# A half-made environment (python without pip, as a failed `python3 -m venv` leaves on Debian)
# is made again.
rm -rf "$venv"
if ! err=$("$py" -m venv "$venv" 2>&1) || ! "$venv/bin/python" -m pip --version >/dev/null 2>&1; then
  rm -rf "$venv"
  ver=$("$py" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null || echo 3)
  [ -n "$err" ] && printf '%s\n' "$err" | sed 's/^/  /' >&2
  echo "cu: '$py -m venv $venv' cannot create a virtual environment with pip." >&2
  echo "cu: on Debian/Ubuntu install the venv module of Python $ver: apt-get install python$ver-venv (or python3-venv), then rerun" >&2
  exit 2
fi
