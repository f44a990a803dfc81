#!/usr/bin/env bash
# Run one command with every `deblursr train` process on this machine paused (SIGSTOP), so that a
# benchmark measures the code and not the training beside it; the trainings continue afterwards
# (SIGCONT, also on error or Ctrl-C). Their wall-clock logs then include the pause.
#
#   bash bench/quiet_run.sh tools/run.sh .venv/bin/python bench/bench_model.py --threads 2
set -u
PIDS=$(pgrep -f "deblursr_core.cli train|deblursr train" | tr '\n' ' ')
resume() { [ -n "$PIDS" ] && kill -CONT $PIDS 2>/dev/null; }
trap resume EXIT INT TERM
[ -n "$PIDS" ] && kill -STOP $PIDS && echo "quiet_run: paused $PIDS" >&2
sleep 1
"$@"
