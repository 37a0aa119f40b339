#!/usr/bin/env bash
# mypy over the package as pip installs it: the folders cell/, service/, scanner_sim/, schemas/ install
# as scancell.* through a package-dir mapping that mypy cannot follow on the editable install, so the
# wheel's own files (built from pyproject.toml, into build/typecheck) are checked; findings name the
# source files.
set -euo pipefail
cd "$(dirname "$0")/.."
T=build/typecheck
rm -rf "$T"
.venv/bin/python -m pip install -q --no-deps --no-build-isolation --no-compile --target "$T" . >&2
rm -rf build/lib build/bdist.* 2>/dev/null || true
set +e
MYPYPATH="$T" .venv/bin/python -m mypy -p scancell "$@" | sed "s#^$T/scancell/##"
rc=${PIPESTATUS[0]}
exit "$rc"
