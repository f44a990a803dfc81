"""A stall detector that ``bench_node.py --watchdog FILE`` loads into the node process (Python
imports ``sitecustomize`` at start-up from this folder on PYTHONPATH; the bench sets it for the
node's process only).

A daemon thread sleeps 2 ms at a time. When it wakes more than ``LATE_S`` late, something kept
it off a CPU or off the GIL that long: it records the wall time, how late, and the innermost
frames of every other thread (whoever held the GIL just before, or what each was doing while the
CPU was taken), and rewrites ``$DEBLURSR_WATCHDOG_OUT`` as JSON (the node leaves with
``os._exit``: nothing runs at exit). Bench-only: the node itself never loads it.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
import traceback

LATE_S = 0.015
PERIOD_S = 0.002


def _stacks() -> dict[str, list[str]]:
    names = {t.ident: t.name for t in threading.enumerate()}
    me = threading.get_ident()
    return {
        names.get(ident, str(ident)): [
            f'{f.name} ({os.path.basename(f.filename)}:{f.lineno})'
            for f in traceback.extract_stack(frame)[-8:]
        ]
        for ident, frame in sys._current_frames().items()
        if ident != me
    }


def _watch(out: str) -> None:
    events: list[dict] = []
    last = time.monotonic()
    while True:
        time.sleep(PERIOD_S)
        now = time.monotonic()
        late = now - last - PERIOD_S
        if late > LATE_S:
            events.append({'t': time.time(), 'late_ms': late * 1e3, 'stacks': _stacks()})
            with open(out + '.tmp', 'w') as fh:
                json.dump(events, fh)
            os.replace(out + '.tmp', out)
        last = time.monotonic()


if os.environ.get('DEBLURSR_WATCHDOG_OUT'):
    threading.Thread(
        target=_watch, args=(os.environ['DEBLURSR_WATCHDOG_OUT'],), daemon=True, name='watchdog'
    ).start()
