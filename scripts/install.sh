#!/usr/bin/env bash
# Create the virtual environment and install the project with everything it needs, saying what it does.
# Idempotent: a second run installs nothing new. Facts behind the order are in README "Installing".
set -euo pipefail
PYTHON=${PYTHON:-python3.11}
VENV=${VENV:-.venv}

command -v "$PYTHON" >/dev/null || PYTHON=python3
if [ ! -x "$VENV/bin/python" ]; then
  echo "install: creating virtual environment $VENV with $($PYTHON --version)"
  "$PYTHON" -m venv "$VENV"
fi
PIP=("$VENV/bin/python" -m pip --disable-pip-version-check)

# open3d needs the system library libusb-1.0 to import.
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "install: installing system package libusb-1.0-0 (needed by open3d)"
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0) >/dev/null
  else
    echo "install: WARNING: libusb-1.0 is missing; run 'sudo apt-get install libusb-1.0-0' or open3d will not import" >&2
  fi
fi

# The run report's browser test drives Debian's Chromium (tests/test_report.py skips, saying so, without it).
if [ ! -x /usr/bin/chromium ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "install: installing system package chromium (for the run report's browser test)"
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) >/dev/null \
      || echo "install: WARNING: could not install chromium; the report's browser test will be skipped" >&2
  else
    echo "install: note: /usr/bin/chromium is absent, so the report's browser test is skipped ('sudo apt-get install chromium')" >&2
  fi
fi

# torch first and pinned: anything that lets the resolver choose would pull a multi-GB CUDA build.
if ! "$VENV/bin/python" -c 'import torch, sys; sys.exit(0 if torch.__version__.startswith("2.13.0") else 1)' 2>/dev/null; then
  echo "install: installing torch 2.13.0 (CPU build)"
  "${PIP[@]}" install -q torch==2.13.0
fi
echo "install: installing the project and its pinned dependencies (extras: ray, dev)"
"${PIP[@]}" install -q -e ".[ray,dev]"
"$VENV/bin/python" -c 'import open3d, pycolmap, cv2, torch, kornia, xgboost, catboost, sklearn, pyarrow, duckdb, av, ray, rerun' \
  && echo "install: ok ($("$VENV/bin/python" -c 'import torch, pycolmap, cv2; print("torch", torch.__version__, "| pycolmap", pycolmap.__version__, "| opencv", cv2.__version__)'))"
