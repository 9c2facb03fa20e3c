#!/usr/bin/env bash
# Run the whole test suite (unit tests of every package + node-level tests over loopback DDS).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup_env.sh"
cd "$ROOT"
# Small matrices everywhere: a BLAS thread pool only spins against the node processes.
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
exec "${TSE_VENV:-$ROOT/.venv}/bin/python" -m pytest "$@"
