#!/usr/bin/env bash
# Installs this repository into the venv prefix $1 the way colcon/ament_python would lay it out, so that
# `ros2 run deblursr_ros <exe>` (where a ros2 CLI exists) and ament_index_python find it:
#   <prefix>/lib/deblursr_ros/<executable>, <prefix>/share/deblursr_ros/{package.xml,launch,config},
#   <prefix>/share/ament_index/resource_index/packages/deblursr_ros.
# The Python packages are installed editable, so the venv runs the working tree.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
V="$1"
"$V/bin/python" -m pip install -q --no-deps --no-build-isolation -e "$ROOT"
mkdir -p "$V/lib/deblursr_ros" "$V/share/deblursr_ros" "$V/share/ament_index/resource_index/packages"
"$V/bin/python" - "$ROOT" "$V" <<'PY'
import configparser, os, sys, stat
root, prefix = sys.argv[1], sys.argv[2]
# The console scripts are declared once, in setup.py's ENTRY_POINTS; read them from there.
sys.path.insert(0, root)
from setup_entry_points import CONSOLE_SCRIPTS
for spec in CONSOLE_SCRIPTS:
    name, target = (s.strip() for s in spec.split('='))
    module, func = target.split(':')
    path = os.path.join(prefix, 'lib', 'deblursr_ros', name)
    with open(path, 'w') as f:
        f.write(f'#!{prefix}/bin/python\nimport sys\nfrom {module} import {func}\nsys.exit({func}())\n')
    os.chmod(path, os.stat(path).st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
PY
cp "$ROOT/package.xml" "$V/share/deblursr_ros/package.xml"
cp "$ROOT/resource/deblursr_ros" "$V/share/ament_index/resource_index/packages/deblursr_ros"
for d in launch config; do
  rm -rf "$V/share/deblursr_ros/$d"
  [ -d "$ROOT/$d" ] && cp -r "$ROOT/$d" "$V/share/deblursr_ros/$d"
done
exit 0
