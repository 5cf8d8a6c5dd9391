#!/usr/bin/env bash
# Install uam with everything the CLI, the shipped policies and the tests need.
# torch is pinned first: on a CPU-only machine an unpinned torch pulls a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")"
python -m pip install --quiet "torch==2.13.0"
python -m pip install --quiet -e ".[dev,ray]"
echo "uam installed: try 'uam-compare --quick', 'uam-demo', 'python -m pytest'"
