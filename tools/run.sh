#!/usr/bin/env bash
# Runs a command inside the project's environment: the .venv, the ament prefix, and DDS kept on this machine
# (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a random ROS_DOMAIN_ID unless one is already set).
# The node itself never forces these: on a robot, discovery must reach the other machines.
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
V="$ROOT/.venv"
export PATH="$V/bin:$PATH"
export AMENT_PREFIX_PATH="$V${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
unset ROS_LOCALHOST_ONLY
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( RANDOM % 100 + 1 ))}"
export PYTHONDONTWRITEBYTECODE=1
exec "$@"
