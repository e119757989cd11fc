#!/usr/bin/env bash
# Creates .venv (repository root) with FMPy, the third-party FMI tool that the
# FMPy comparison test (crates/capsimo-fmu/tests/fmpy.rs) simulates our
# exported FMUs with. Idempotent: does nothing when FMPy already imports.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ -x .venv/bin/python ] && .venv/bin/python -c "import fmpy" >/dev/null 2>&1; then
  echo "FMPy already installed in .venv"
  exit 0
fi
python3 -m venv .venv
.venv/bin/pip install --quiet --disable-pip-version-check "fmpy==0.3.32"
.venv/bin/python -c "import fmpy; print('FMPy', fmpy.__version__, 'installed in .venv')"
