#!/usr/bin/env bash
# Install uam-merge with everything the CLIs, the shipped policies and the tests need,
# into the Python environment that is active now (make one first: see the README).
set -euo pipefail
cd "$(dirname "$0")"

PY="${PYTHON:-python}"
if ! command -v "$PY" >/dev/null 2>&1; then
  if command -v python3 >/dev/null 2>&1; then PY=python3; else
    echo "install.sh: no 'python' or 'python3' on PATH; install Python >= 3.10 first" >&2; exit 1
  fi
fi
if ! "$PY" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 10) else 1)'; then
  echo "install.sh: Python >= 3.10 is needed; $PY is $("$PY" -V 2>&1)" >&2; exit 1
fi
if ! "$PY" -c 'import sys; sys.exit(0 if sys.prefix != sys.base_prefix or "CONDA_PREFIX" in __import__("os").environ else 1)'; then
  echo "install.sh: run me inside a virtual environment, so that nothing is installed into the system Python:" >&2
  echo "    python3 -m venv .venv && source .venv/bin/activate && bash install.sh" >&2
  exit 1
fi

# torch first, pinned: on a CPU-only machine an unpinned torch (or one pulled in by
# stable-baselines3) is a multi-GB CUDA build. Where the default index serves CUDA
# wheels, get the CPU build from PyTorch's CPU index instead:
#     pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
"$PY" -m pip install --quiet "torch==2.13.0"
"$PY" -m pip install --quiet -e ".[dev,ray]"
echo "uam-merge installed: try 'uam-compare --quick', 'uam-demo', 'python -m pytest'"
