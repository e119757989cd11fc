#!/usr/bin/env bash
# Creates .venv-fastsim (repository root) with FASTSim 3.1.0 (NREL, Apache-2.0), the
# third-party vehicle simulator the Ford Fusion cross-check
# (crates/capsimo-vehicles/tests/fastsim_fusion.rs) runs on the same cycles. Its own venv:
# FASTSim pulls in numpy, pandas, polars and plotly (about 500 MB), which the FMPy venv
# does not need. Idempotent: does nothing when FASTSim 3.1.0 already imports.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ -x .venv-fastsim/bin/python ] && .venv-fastsim/bin/python -c "import fastsim, sys; sys.exit(fastsim.__version__ != '3.1.0')" >/dev/null 2>&1; then
  echo "FASTSim 3.1.0 already installed in .venv-fastsim"
  exit 0
fi
python3 -m venv .venv-fastsim
.venv-fastsim/bin/pip install --quiet --disable-pip-version-check "fastsim==3.1.0"
.venv-fastsim/bin/python -c "import fastsim; print('FASTSim', fastsim.__version__, 'installed in .venv-fastsim')"
