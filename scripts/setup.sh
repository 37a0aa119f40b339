#!/usr/bin/env bash
# Prepare a fresh machine: the system library open3d needs, a virtual environment, and exactly the
# packages of the lock (requirements/lock.txt: every transitive package, exact versions and hashes,
# generated from pyproject.toml by `make lock`), then scancell itself as an editable install.
# Idempotent: re-running is cheap when neither the lock nor pyproject.toml changed.
#   scripts/setup.sh [--browser]      the locked set into .venv (--browser: also Debian's Chromium)
#   scripts/setup.sh --latest         the newest versions pyproject.toml's ranges allow, into .venv-latest
set -euo pipefail
cd "$(dirname "$0")/.."

MODE=locked
BROWSER=0
for arg in "$@"; do
  case "$arg" in
    --browser) BROWSER=1 ;;
    --latest) MODE=latest ;;
    *) echo "[setup] unknown option $arg (use --browser and/or --latest)" >&2; exit 2 ;;
  esac
done

SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
APT_UPDATED=0
apt_install() {
  if [ "$APT_UPDATED" -eq 0 ]; then $SUDO apt-get update -qq >&2; APT_UPDATED=1; fi
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "$@" >&2
}
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  echo "[setup] installing libusb-1.0-0 (needed by open3d)" >&2
  apt_install libusb-1.0-0
fi
# Debian's Chromium for the console's browser tests (Playwright drives it; it never downloads a browser)
if [ "$BROWSER" -eq 1 ] && [ ! -x /usr/bin/chromium ]; then
  echo "[setup] installing chromium (the console's browser tests)" >&2
  apt_install chromium fonts-dejavu-core
fi
# the independent JavaScript clients the suite tests against (tests/js: @foxglove/ws-protocol), exactly
# as their lock names them; Debian's nodejs when the machine has no node
if [ "$BROWSER" -eq 1 ]; then
  command -v node >/dev/null 2>&1 || apt_install nodejs npm
  if [ ! -f tests/js/node_modules/.installed ] || ! cmp -s tests/js/package-lock.json tests/js/node_modules/.installed; then
    echo "[setup] installing the JavaScript test clients (npm ci in tests/js)" >&2
    (cd tests/js && npm ci --no-audit --no-fund --loglevel=error >&2) && cp tests/js/package-lock.json tests/js/node_modules/.installed
  fi
fi

# the console page's partial Plotly bundle (service/console/web, 1.7 MB of the full 4.9 MB), when npm is
# here; without it the console serves the Python plotly package's full bundle
W=service/console/web
if command -v npm >/dev/null 2>&1 && { [ ! -f $W/node_modules/.installed ] || ! cmp -s $W/package-lock.json $W/node_modules/.installed; }; then
  echo "[setup] installing the console's Plotly partial bundle (npm ci in $W)" >&2
  if (cd $W && npm ci --no-audit --no-fund --loglevel=error >&2); then
    cp $W/package-lock.json $W/node_modules/.installed
  else
    echo "[setup] warning: npm ci in $W failed; the console serves the full Plotly bundle" >&2
  fi
fi

PY="${PYTHON:-python3}"
if [ "$MODE" = latest ]; then
  # Drift finder (make test-latest): no lock, the newest releases inside pyproject.toml's ranges.
  VENV=.venv-latest
  [ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
  echo "[setup] installing the newest versions pyproject.toml allows into $VENV" >&2
  "$VENV/bin/python" -m pip install -q --upgrade --upgrade-strategy eager -e '.[test]' >&2
  "$VENV/bin/python" -m pip freeze --exclude-editable > "$VENV/versions.txt"
  "$VENV/bin/scancell" warmup >/dev/null
  exit 0
fi

LOCK=requirements/lock.txt
if [ ! -s "$LOCK" ]; then
  echo "[setup] error: $LOCK is missing or empty. Regenerate it from pyproject.toml with 'make lock'" >&2
  echo "        (or: python3 -m pip install uv && python3 -m uv pip compile pyproject.toml requirements/build.in" >&2
  echo "         --extra test --extra dev --generate-hashes --python-version 3.11 -o $LOCK)" >&2
  exit 3
fi
if ! grep -q -- '--hash=sha256:' "$LOCK" || grep -Eq '^[A-Za-z0-9_.-]+[<>~]' "$LOCK"; then
  echo "[setup] error: $LOCK is not a hashed lock of exact versions; regenerate it with 'make lock'" >&2
  exit 3
fi

if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv" >&2
  "$PY" -m venv .venv
fi
STAMP=.venv/.scancell-installed
WANT="$(cat "$LOCK" pyproject.toml | sha256sum | cut -d' ' -f1)"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ]; then
  echo "[setup] installing the locked dependency set ($LOCK) into .venv" >&2
  if ! .venv/bin/python -m pip install -q --require-hashes --no-deps -r "$LOCK" >&2; then
    echo "[setup] error: pip could not install $LOCK (a hash or version it names is wrong or unavailable);" >&2
    echo "        regenerate it with 'make lock'" >&2
    exit 3
  fi
  .venv/bin/python -m pip install -q --no-deps --no-build-isolation -e . >&2
  if ! .venv/bin/python -m pip check >&2; then
    echo "[setup] error: the installed set does not satisfy pyproject.toml; regenerate the lock with 'make lock'" >&2
    exit 3
  fi
  echo "[setup] compiling numba's kernels into their cache (scancell warmup)" >&2
  .venv/bin/scancell warmup >/dev/null
  echo "$WANT" > "$STAMP"
fi
