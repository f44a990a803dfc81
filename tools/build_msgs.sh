#!/usr/bin/env bash
# Builds the wire-compatible event message packages from msgs/ with rosidl from PyPI wheels (docs/ARCHITECTURE.md,
# "Environment"): tools/build_msgs.sh PREFIX [PACKAGE ...]
#   PREFIX   the venv that has rosidl (requirements-msgbuild.txt); the packages are installed into it, or into
#            $MSGS_PREFIX where that is set (then put $MSGS_PREFIX/lib/python3.X/site-packages on PYTHONPATH,
#            $MSGS_PREFIX/lib on LD_LIBRARY_PATH and $MSGS_PREFIX on AMENT_PREFIX_PATH)
#   PACKAGE  the msgs/ packages to build (default: all of them)
# The wheels' CMake exports hard-code the wheel build machine's Python and numpy include paths: rewrite them to
# this interpreter's first.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
V="$1"; shift
PACKAGES=("$@")
[ ${#PACKAGES[@]} -gt 0 ] || PACKAGES=(event_camera_msgs dvs_msgs event_array_msgs)
DEST="${MSGS_PREFIX:-$V}"
PYINC=$("$V/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
NPINC=$("$V/bin/python" -c 'import numpy; print(numpy.get_include())')
# (grep finds nothing once they are rewritten: a second run changes nothing)
{ grep -rl --include='*.cmake' -e '/opt/python/cp311-cp311' "$V/share" "$V/lib" 2>/dev/null || true; } | while read -r f; do
  sed -i -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#$NPINC#g" \
         -e "s#/opt/python/cp311-cp311/include/python3.11#$PYINC#g" "$f"
done
GEN=Ninja; command -v ninja >/dev/null || GEN="Unix Makefiles"
for P in "${PACKAGES[@]}"; do
  B="$DEST/build/msgs/$P"
  rm -rf "$B"; mkdir -p "$B"
  echo "[build_msgs] $P -> $DEST"
  ( export AMENT_PREFIX_PATH="$DEST:$V" PATH="$V/bin:$PATH"
    cmake -S "$ROOT/msgs/$P" -B "$B" -G "$GEN" -DCMAKE_PREFIX_PATH="$DEST;$V" -DCMAKE_INSTALL_PREFIX="$DEST" \
      -DPython3_EXECUTABLE="$V/bin/python" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release > "$B.log" 2>&1 \
    && cmake --build "$B" -j2 >> "$B.log" 2>&1 && cmake --install "$B" >> "$B.log" 2>&1 ) \
    || { echo "[build_msgs] $P failed; log: $B.log"; tail -30 "$B.log"; exit 1; }
done
SITE=$("$V/bin/python" -c 'import sys; print(f"lib/python{sys.version_info[0]}.{sys.version_info[1]}/site-packages")')
IMPORTS=$(printf '%s.msg, ' "${PACKAGES[@]}"); IMPORTS="${IMPORTS%, }"
PYTHONPATH="$DEST/$SITE${PYTHONPATH:+:$PYTHONPATH}" LD_LIBRARY_PATH="$DEST/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" \
  "$V/bin/python" -c "import $IMPORTS; print('[build_msgs] ok: ${PACKAGES[*]}')"
