#!/usr/bin/env bash
# Create (or refresh) the workspace virtual environment in .venv. Idempotent: a venv whose
# recorded input hash matches requirements + constraints + package manifests is reused as is.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${TSE_VENV:-$ROOT/.venv}"
PY="${PYTHON:-python3}"

hash_inputs() {
  cat "$ROOT/requirements/requirements.txt" "$ROOT/requirements/constraints.txt" \
      "$ROOT"/src/*/setup.py "$ROOT"/src/*/setup.cfg "$ROOT"/src/*/package.xml | sha256sum | cut -d' ' -f1
}

# Debian packages the test suite needs, so that the README's two commands work on a machine
# that never ran .ci/run: socat (Modbus RTU over a pty pair) and headless Chromium with its
# driver (the operator station's browser tests).
need=()
command -v socat >/dev/null 2>&1 || need+=(socat)
command -v chromium >/dev/null 2>&1 || need+=(chromium)
command -v chromedriver >/dev/null 2>&1 || need+=(chromium-driver)
if (( ${#need[@]} )); then
  if [[ $(id -u) -eq 0 ]] && command -v apt-get >/dev/null 2>&1; then
    echo "[setup] installing ${need[*]} (apt-get)" >&2
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" \
        >/dev/null; } || echo "[setup] installing ${need[*]} failed" >&2
  else
    echo "[setup] missing ${need[*]} and not root (or no apt-get): install them, or the RTU" \
         "and browser tests fail" >&2
  fi
fi

want="$(hash_inputs)"
if [[ -x "$VENV/bin/python" && -f "$VENV/.tse-inputs" && "$(cat "$VENV/.tse-inputs")" == "$want" ]]; then
  exit 0
fi

echo "[setup] creating/updating $VENV" >&2
"$PY" -c 'import sys; assert sys.version_info >= (3, 11), "Python 3.11+ needed"'
[[ -x "$VENV/bin/python" ]] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null 2>&1 || true
"$VENV/bin/python" -m pip install -q -c "$ROOT/requirements/constraints.txt" \
    -r "$ROOT/requirements/requirements.txt" 2>&1 | grep -v "is ignored: it is neither" >&2 || true
# Editable installs, so console entry points exist and source edits take effect immediately.
for pkg in "$ROOT"/src/tse_*; do
  args+=(-e "$pkg")
done
log="$VENV/.tse-editable.log"
"$VENV/bin/python" -m pip install -q --no-deps --no-build-isolation "${args[@]}" >"$log" 2>&1 \
  || { cat "$log" >&2; echo "[setup] editable install failed" >&2; exit 1; }
"$VENV/bin/python" -c 'import rclpy, numpy, scipy, control, osqp, rosbags, aiohttp, tse_bringup, tse_hmi' \
  || { echo "[setup] environment is broken" >&2; exit 1; }
echo "$want" > "$VENV/.tse-inputs"
