#!/usr/bin/env bash
# mypy over the installed namespace: the folders cell/, service/, scanner_sim/, schemas/ install as
# scancell.* through a package-dir mapping that mypy cannot follow, so it checks a symlinked view.
set -euo pipefail
cd "$(dirname "$0")/.."
VIEW=.mypy-view
rm -rf "$VIEW"
mkdir -p "$VIEW/scancell"
for d in cell service scanner_sim schemas; do ln -s "../../$d" "$VIEW/scancell/$d"; done
MYPYPATH="$VIEW" .venv/bin/python -m mypy -p scancell "$@"
