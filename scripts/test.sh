#!/usr/bin/env bash
# Run the whole test suite (unit tests of every package + node-level tests over loopback DDS).
#
# Without arguments, three phases on the two cores:
#   1. the pure tests (no processes, servers or browser) on both cores (pytest-xdist);
#   2. the node-level tests (marked `serial` by conftest.py) in two streams side by side: the
#      full-graph tests of test/ and the single-node tests of the bringup, MPC, identification
#      and operator-station packages (each stream runs its tests one at a time);
#   3. alone: the simulator's and the field drivers' tests, whose pacing and rate-limit checks
#      measure wall time and need the CPU to themselves.
# With arguments, one plain pytest run with them (e.g. `bash scripts/test.sh -k excitation`).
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
GRAPHS=(test)
NODES=(src/tse_bringup/test src/tse_mpc/test src/tse_ident/test src/tse_hmi/test)
ALONE=(src/tse_sim/test src/tse_drivers/test)
log="$(mktemp -t tse_graph_tests.XXXXXX)"
trap 'rm -f "$log"' EXIT

"$PY" -m pytest -m 'not serial' -n 2
pure=$?
"$PY" -m pytest -m serial "${GRAPHS[@]}" >"$log" 2>&1 &
graphs_pid=$!
"$PY" -m pytest -m serial "${NODES[@]}"
nodes=$?
wait "$graphs_pid"
graphs=$?
echo "================ full-graph tests (test/), run beside the node tests ================"
cat "$log"
"$PY" -m pytest -m serial "${ALONE[@]}"
alone=$?
echo "[test.sh] exit codes: pure $pure, full-graph $graphs, nodes $nodes, sim+drivers $alone"
(( pure == 0 && graphs == 0 && nodes == 0 && alone == 0 ))
