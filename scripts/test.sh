#!/usr/bin/env bash
# Install the project with its test tools and run lint, types and the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh --dev
. .venv/bin/activate
ruff check backend worker tests bench migrations
mypy
python -m pytest "$@"
