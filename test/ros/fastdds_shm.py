"""The Fast DDS shared-memory files of one process, to check that a stopped process left none of
its own behind, whatever other DDS processes on the machine do meanwhile.

A participant creates a data segment (``/dev/shm/fastrtps_<id>``) and, per port it listens on, a
port segment (``fastrtps_port<n>``) with a liveness lock (``..._el``). A process maps its own
files and those of the peers it talks to; of those, the files that existed before it started, and
those another live process (not this test) still maps, belong to someone else: a participant of
another run that happens to share the domain, say.
"""

from __future__ import annotations

import os
import pathlib

__all__ = ['left_behind', 'mapped_segments', 'segments_now']

_SHM = pathlib.Path('/dev/shm')


def segments_now() -> set[str]:
    """Every Fast DDS file in /dev/shm now (full paths)."""
    return {str(p) for p in _SHM.glob('fastrtps_*')}


def mapped_segments(pid: int) -> set[str]:
    """The Fast DDS files process ``pid`` has mapped (empty once it is gone)."""
    try:
        maps = pathlib.Path(f'/proc/{pid}/maps').read_text()
    except OSError:
        return set()
    return {line.split()[-1] for line in maps.splitlines() if '/dev/shm/fastrtps_' in line}


def _mapped_by_other_processes() -> set[str]:
    """What every live process but this one maps now."""
    mapped: set[str] = set()
    for entry in os.listdir('/proc'):
        if entry.isdigit() and int(entry) != os.getpid():
            mapped |= mapped_segments(int(entry))
    return mapped


def left_behind(own: set[str]) -> set[str]:
    """Of a stopped process's own files, those still there: its data segments, and the liveness
    locks of the ports it listened on. A port segment itself may stay while a peer (this test)
    still holds it open: Fast DDS treats a port without its lock as free, and the last sender
    removes it. Files another live process maps are its owner's, not the stopped process's."""
    others = _mapped_by_other_processes()
    data = {s for s in own if 'port' not in s and s not in others}
    locks = {s + '_el' for s in own if 'port' in s and not s.endswith('_el') and s not in others}
    return {s for s in data | locks if pathlib.Path(s).exists()}
