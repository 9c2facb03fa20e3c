#!/usr/bin/env bash
# Run the whole test suite (unit tests of every package + node-level tests over loopback DDS).
#
# Without arguments: the pure tests (no processes, servers or browser) run on both cores
# (pytest-xdist), then the node-level tests marked `serial` by conftest.py one at a time,
# because their timing checks need the CPU they measure. With arguments, one plain pytest run
# with those arguments (e.g. `bash scripts/test.sh -k excitation`).
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup_env.sh" || exit $?
cd "$ROOT"
# Small matrices everywhere: a BLAS thread pool only spins against the node processes.
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
PY="${TSE_VENV:-$ROOT/.venv}/bin/python"
if [[ $# -gt 0 ]]; then
  exec "$PY" -m pytest "$@"
fi
workers="$(nproc 2>/dev/null || echo 2)"
(( workers > 2 )) && workers=2
"$PY" -m pytest -m 'not serial' -n "$workers"
pure=$?
"$PY" -m pytest -m serial
serial=$?
echo "[test.sh] pure tests: exit $pure; node-level tests: exit $serial"
(( pure == 0 && serial == 0 ))
