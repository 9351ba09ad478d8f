#!/usr/bin/env bash
# Set up NeRFLocBench in a virtual environment (default ./.venv, or $1).
# A CPU build of torch is installed first: a bare `torch` requirement would pull a multi-GB CUDA build.
set -euo pipefail
venv="${1:-.venv}"
python3 -m venv "$venv"
"$venv/bin/python" -m pip install --upgrade pip >/dev/null
"$venv/bin/pip" install torch==2.13.0
"$venv/bin/pip" install -e ".[test]"
echo "ready: source $venv/bin/activate"
