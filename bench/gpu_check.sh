#!/usr/bin/env bash
# One short GPU check (a few minutes): the model bench (bench/bench_model.py: every
# preset, 180x240 and 260x346, network + render N=14/120 + the full deblur call, and the fast renderer
# against the reference loop) with device=cuda, plus the voxelizer and decoders it feeds on.
#
#   bash bench/gpu_check.sh                      # on a machine with a GPU
#   bash bench/gpu_check.sh --device cpu --presets fast    # the same script on a CPU-only machine
#   PYTHON=/opt/venv/bin/python bash bench/gpu_check.sh    # a given interpreter
#
# It needs a python with torch (a CUDA build for --device cuda) and numpy: $PYTHON, else the repo's
# .venv, else python3 on PATH; with --install it pip-installs what is missing (numpy, torch, psutil)
# for the current user first (needs a package index). Everything else comes from this checkout
# (PYTHONPATH=repo root, nothing is installed). Results: bench/results/gpu/ (JSON + a log).
# Any argument it does not know goes to bench_model.py (e.g. --repeats 11, --presets fast base).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"
DEVICE=cuda
OUT="$ROOT/bench/results/gpu"
INSTALL=0
PASS=()
while [ $# -gt 0 ]; do
  case "$1" in
    --device) DEVICE="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    --install) INSTALL=1; shift ;;
    -h|--help) sed -n '2,15p' "$0"; exit 0 ;;
    *) PASS+=("$1"); shift ;;
  esac
done
mkdir -p "$OUT"

has_torch() {  # usable interpreter: torch imports (and sees a GPU when the device is cuda)
  "$1" - "$DEVICE" <<'PY' >/dev/null 2>&1
import sys
import numpy, torch  # noqa: F401
sys.exit(0 if not sys.argv[1].startswith('cuda') or torch.cuda.is_available() else 1)
PY
}

PY=""
for candidate in "${PYTHON:-}" "$ROOT/.venv/bin/python" python3 python; do
  if [ -n "$candidate" ] && command -v "$candidate" >/dev/null 2>&1 && has_torch "$candidate"; then
    PY="$candidate"; break
  fi
done
if [ -z "$PY" ] && [ "$INSTALL" = 1 ]; then
  PY="$(command -v python3)"
  "$PY" -m pip install --user --quiet numpy torch psutil
  has_torch "$PY" || PY=""
fi
if [ -z "$PY" ]; then
  echo "gpu_check: no python with torch${DEVICE:+ for device $DEVICE} found (tried \$PYTHON, .venv, python3);" >&2
  echo "  set PYTHON=/path/to/python, or pass --install, or --device cpu" >&2
  exit 2
fi

export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}" PYTHONDONTWRITEBYTECODE=1
LOG="$OUT/gpu_check_$DEVICE.log"
{
  echo "# gpu_check $(date -u +%Y-%m-%dT%H:%M:%SZ) device=$DEVICE python=$PY"
  "$PY" - "$DEVICE" <<'PY'
import os, platform, sys
import torch
print(f'torch {torch.__version__}, cuda build {torch.version.cuda}, {os.cpu_count()} CPU cores, '
      f'{platform.processor() or platform.machine()}')
if sys.argv[1].startswith('cuda'):
    p = torch.cuda.get_device_properties(torch.device(sys.argv[1]))
    print(f'GPU: {p.name}, {p.total_memory / 2**30:.1f} GiB, compute capability {p.major}.{p.minor}')
PY
  command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total,utilization.gpu \
    --format=csv || true
  uptime || true
  timeout 420 "$PY" bench/bench_model.py --device "$DEVICE" --out "$OUT/model_$DEVICE.json" "${PASS[@]}"
  timeout 60 "$PY" bench/bench_voxel.py --device "$DEVICE" --events 1000000 --repeat 3 --out "$OUT/voxel_$DEVICE.json" \
    || echo "gpu_check: bench_voxel failed (rc $?)"
} 2>&1 | tee "$LOG"
echo "gpu_check: results in $OUT"
