#!/usr/bin/env bash
# The main job: create the environment if missing, then run the default scenario on the full
# node graph (every node its own process, accelerated sim time) and print its metrics and where
# the bag and the figure went. Extra arguments go to `tse scenario` (e.g. tm_step --controller pi).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup_env.sh"
cd "$ROOT"
if [[ $# -eq 0 || "$1" == -* && "$1" != --list ]]; then
  set -- "${TSE_MAIN_SCENARIO:-tm_step}" "$@"
fi
exec "${TSE_VENV:-$ROOT/.venv}/bin/tse" scenario "$@"
