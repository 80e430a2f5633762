#!/usr/bin/env bash
# Make the virtual environment .venv/ in this folder and install cspace_bayes into it.
#   ./setup.sh           the library and its command line
#   ./setup.sh --test    also what the tests need (pytest, ruff) and, where apt-get can
#                        install it (as root), Debian's Chromium for the report's render test
# It looks for a Python 3.12 or newer by itself: $PYTHON if set, then python3.14 ... python3
# on PATH, then the versions installed under pyenv. An existing .venv is reused when its
# Python is new enough.
set -euo pipefail
cd "$(dirname "$0")"

extras=""
browser=0
for arg in "$@"; do
  case "$arg" in
    --test) extras="[test]"; browser=1 ;;
    *) echo "setup.sh: unknown option '$arg' (known: --test)" >&2; exit 2 ;;
  esac
done

new_enough() { "$1" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1; }

find_python() {
  local c
  for c in ${PYTHON:-} python3.14 python3.13 python3.12 python3 python; do
    if command -v "$c" >/dev/null 2>&1 && new_enough "$c"; then command -v "$c"; return 0; fi
  done
  local root
  root=$( (pyenv root 2>/dev/null) || echo "$HOME/.pyenv")
  for c in $(ls -d "$root"/versions/3.* 2>/dev/null | sort -V -r); do
    if [ -x "$c/bin/python3" ] && new_enough "$c/bin/python3"; then echo "$c/bin/python3"; return 0; fi
  done
  return 1
}

if [ -x .venv/bin/python ] && new_enough .venv/bin/python; then
  :
else
  py=$(find_python) || {
    echo "setup.sh: no Python 3.12 or newer found; install one, or name it with PYTHON=/path/to/python3.12 ./setup.sh" >&2
    exit 1
  }
  rm -rf .venv
  "$py" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e ".${extras}"

if [ "$browser" = 1 ] && ! command -v chromium >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    { apt-get install -y --no-install-recommends chromium >/dev/null 2>&1 ||
      { apt-get update >/dev/null 2>&1 && apt-get install -y --no-install-recommends chromium >/dev/null 2>&1; }; } ||
      echo "setup.sh: could not install chromium; the report's render test will be skipped" >&2
  else
    echo "setup.sh: chromium not found; the report's render test will be skipped" >&2
  fi
fi
