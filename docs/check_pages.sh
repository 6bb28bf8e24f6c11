#!/usr/bin/env bash
# Build the site (warnings are errors), then look at it in headless Chromium (docs/check_pages.py).
set -euo pipefail
cd "$(dirname "$0")/.."
sphinx-build -W -q -b html docs docs/_build/html
python docs/check_pages.py "$@"
