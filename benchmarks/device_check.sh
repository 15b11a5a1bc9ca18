#!/usr/bin/env bash
# One short check of a machine's accelerator (docs/benchmarks.md#device-check): closed-loop throughput at
# 4096 / 65536 / 10^6 variants, the 60 s paper sweep rate and the 10^6 x 60 s estimate, gradient cost; JSON
# on stdout, a table on stderr. On a GPU machine install the CUDA wheels first:
#   pip install -c constraints.txt -e ".[cuda]"
# Runs on CPU too; --smoke runs every part at toy sizes (the test suite does), --json FILE also writes the JSON
# (a relative FILE is relative to the repository root). $PYTHON picks the interpreter (default python3).
set -euo pipefail
cd "$(dirname "$0")/.."
if command -v nvidia-smi >/dev/null 2>&1; then
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader >&2 || true
fi
exec "${PYTHON:-python3}" benchmarks/device_check.py "$@"
