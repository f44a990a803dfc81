#!/usr/bin/env bash
# Builds the wire-compatible event_camera_msgs and dvs_msgs from msgs/ into the venv prefix $1 with rosidl from
# PyPI wheels (docs/ARCHITECTURE.md, "Environment"). The wheels' CMake exports hard-code the wheel build
# machine's Python and numpy include paths: rewrite them to this interpreter's first.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
V="$1"
PYINC=$("$V/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
NPINC=$("$V/bin/python" -c 'import numpy; print(numpy.get_include())')
grep -rl --include='*.cmake' -e '/opt/python/cp311-cp311' "$V/share" "$V/lib" 2>/dev/null | while read -r f; do
  sed -i -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#$NPINC#g" \
         -e "s#/opt/python/cp311-cp311/include/python3.11#$PYINC#g" "$f"
done
GEN=Ninja; command -v ninja >/dev/null || GEN="Unix Makefiles"
for P in event_camera_msgs dvs_msgs; do
  B="$V/build/msgs/$P"
  rm -rf "$B"; mkdir -p "$B"
  echo "[build_msgs] $P"
  ( export AMENT_PREFIX_PATH="$V" PATH="$V/bin:$PATH"
    cmake -S "$ROOT/msgs/$P" -B "$B" -G "$GEN" -DCMAKE_PREFIX_PATH="$V" -DCMAKE_INSTALL_PREFIX="$V" \
      -DPython3_EXECUTABLE="$V/bin/python" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release > "$B.log" 2>&1 \
    && cmake --build "$B" -j2 >> "$B.log" 2>&1 && cmake --install "$B" >> "$B.log" 2>&1 ) \
    || { echo "[build_msgs] $P failed; log: $B.log"; tail -30 "$B.log"; exit 1; }
done
"$V/bin/python" -c 'import event_camera_msgs.msg, dvs_msgs.msg; print("[build_msgs] ok")'
