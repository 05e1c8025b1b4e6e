#!/usr/bin/env bash
# Prints the path of a Python >= 3.12 interpreter (jax >= 0.11.2 needs it; on 3.11 pip resolves a jax whose MJX is
# ~70x slower on the CPU). Looks on the PATH first, then in pyenv's and uv's usual folders.
set -u
candidates=(python3.14 python3.13 python3.12 python3 python)
for dir in "$HOME"/.pyenv/versions/3.1[2-9]*/bin /usr/local/bin /usr/bin; do
  for name in python3.14 python3.13 python3.12; do
    [ -x "$dir/$name" ] && candidates+=("$dir/$name")
  done
done
for c in "${candidates[@]}"; do
  if "$c" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1; then
    command -v "$c" 2>/dev/null || echo "$c"
    exit 0
  fi
done
echo "error: no Python >= 3.12 found (install one, or run: make PYTHON=/path/to/python3.12)" >&2
exit 1
