#!/usr/bin/env bash
# Run the whole test suite (unit tests of every package + node-level tests over loopback DDS).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup_env.sh"
cd "$ROOT"
exec "${TSE_VENV:-$ROOT/.venv}/bin/python" -m pytest "$@"
