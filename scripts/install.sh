#!/usr/bin/env bash
# Create .venv and install ccong into it (--dev adds the test tools and headless Chromium).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
if [ "${1:-}" = "--dev" ]; then
  .venv/bin/python -m pip install -q -e '.[dev]'
  # Debian's chromium for the browser tests; docker-compose (the client only) to check docker-compose.yml
  missing=""
  command -v chromium >/dev/null 2>&1 || missing="$missing chromium"
  { docker compose version >/dev/null 2>&1 || command -v docker-compose >/dev/null 2>&1; } || missing="$missing docker-compose"
  if [ -n "$missing" ]; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing) >/dev/null \
      || echo "warning: could not install$missing with apt-get; the tests that need it will say so" >&2
  fi
else
  .venv/bin/python -m pip install -q -e .
fi
