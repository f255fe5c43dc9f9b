#!/usr/bin/env bash
# Create the Python venv with the official TabPFN v2.2.1 (and the torch it pulls from PyPI)
# used by model/generate.py, regressor/generate.py and crates/tabpfn/bench/forward to make golden data and
# timings. Run by hand, not by CI.
#   crates/tabpfn/tests/golden/setup.sh [VENV_DIR]      (default: build/venv-tabpfn)
# Only PyPI is reachable here, so torch comes as the PyPI (CUDA) build; it runs on CPU.
set -euo pipefail
cd "$(dirname "$0")/../../../.."  # the repository root
VENV="${1:-build/venv-tabpfn}"
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
fi
"$VENV/bin/pip" install --quiet --upgrade pip
"$VENV/bin/pip" install "tabpfn==2.2.1"
"$VENV/bin/python" -c "import tabpfn, torch; print('tabpfn', tabpfn.__version__ if hasattr(tabpfn,'__version__') else '2.2.1', 'torch', torch.__version__)"
