"""Exposure windows from trigger edges: a frame camera wired to the event camera's trigger input
marks each exposure in the event clock (evt3 EXT_TRIGGER words, decoded into
``EventDecoder.last_triggers``). Plain numpy, no ROS.

A pulse runs from the edge that opens the exposure (``start_edge``: rising for an active-high
exposure signal) to the next edge of the other kind. A frame is paired with the pulse whose point
at the frame's ``stamp_position`` (start, mid or end) is nearest to its stamp, in the event
clock; the pairing is accepted within half the pulse period (so it is unambiguous) and is final
once a pulse beyond the stamp is known or the stream has passed the stamp by that much.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ['TRIGGER_EDGES', 'Pairing', 'TriggerExposures']

TRIGGER_EDGES: tuple[str, ...] = ('rising', 'falling')
_KEPT_PULSES = 512  # 17 s at 30 Hz, 0.5 s at 1 kHz: frames wait window_timeout_s at most


@dataclass(frozen=True)
class Pairing:
    """The outcome of ``TriggerExposures.pair``: ``status`` 'paired' (with ``window``), 'wait'
    (not decidable yet) or 'missing' (with ``reason``)."""

    status: str
    window: tuple[int, int] | None = None
    reason: str = ''


class TriggerExposures:
    """The pulses of one trigger channel (``channel`` -1: every channel's edges as one signal)."""

    def __init__(self, channel: int = -1, start_edge: str = 'rising') -> None:
        if start_edge not in TRIGGER_EDGES:
            raise ValueError(
                f'start_edge must be one of {", ".join(TRIGGER_EDGES)}, got {start_edge!r}'
            )
        self.channel = int(channel)
        self._start_value = 1 if start_edge == 'rising' else 0
        self.reset()

    def reset(self) -> None:
        self.pulses: collections.deque[tuple[int, int]] = collections.deque(maxlen=_KEPT_PULSES)
        self._open_ns: int | None = None
        self.stream_ns: int | None = None  # the newest time the stream is known to have reached
        self.edges = 0  # edges of our channel
        self.channels_seen: set[int] = set()

    def add(self, triggers: NDArray) -> None:
        """Trigger edges (TRIGGER_DTYPE, stream order) of one packet."""
        if triggers.size == 0:
            return
        self.channels_seen.update(int(c) for c in np.unique(triggers['id']))
        if self.channel >= 0:
            triggers = triggers[triggers['id'] == self.channel]
        for t, edge in zip(triggers['t'].tolist(), triggers['edge'].tolist(), strict=True):
            self.edges += 1
            if edge == self._start_value:
                self._open_ns = t  # a second opening edge replaces an unclosed one
            elif self._open_ns is not None and t > self._open_ns:
                self.pulses.append((self._open_ns, t))
                self._open_ns = None
            self.advance(t)

    def advance(self, t_ns: int) -> None:
        """The stream has reached ``t_ns`` (events up to there arrived): no edge can come
        before it any more."""
        if self.stream_ns is None or t_ns > self.stream_ns:
            self.stream_ns = int(t_ns)

    def period_ns(self) -> int | None:
        """The median start-to-start spacing of the recent pulses (None below two pulses)."""
        if len(self.pulses) < 2:
            return None
        starts = np.fromiter((p[0] for p in list(self.pulses)[-64:]), np.int64)
        return int(np.median(np.diff(starts)))

    def pair(self, stamp_ns: int, stamp_position: str) -> Pairing:
        """The exposure of a frame stamped ``stamp_ns`` (event clock) at ``stamp_position``."""
        period = self.period_ns()
        if period is None:
            return Pairing('wait')
        tolerance = period // 2
        refs = np.fromiter((_point(p, stamp_position) for p in self.pulses), np.int64)
        best = int(np.argmin(np.abs(refs - stamp_ns)))
        decided = bool(refs[-1] > stamp_ns) or (
            self.stream_ns is not None and self.stream_ns > stamp_ns + tolerance
        )
        if not decided:
            return Pairing('wait')
        distance = int(refs[best]) - stamp_ns
        if abs(distance) > tolerance:
            return Pairing(
                'missing',
                reason=f'the nearest trigger pulse is {distance / 1e6:+.3f} ms from the frame '
                f'stamp at {stamp_position} of the exposure, more than half the pulse period '
                f'({period / 1e6:.3f} ms)',
            )
        return Pairing('paired', self.pulses[best])

    def describe_missing(self) -> str:
        """Why no pulse is there at all: no edges, or edges on other channels only."""
        which = 'any channel' if self.channel < 0 else f'channel {self.channel}'
        seen = sorted(self.channels_seen)
        if self.edges == 0:
            return (
                f'no trigger edge on {which} arrived'
                + (f' (edges came on channels {seen}: set trigger_channel)' if seen else '')
                + ': is the frame camera wired to the trigger input, and trigger_in enabled '
                'in the event camera driver?'
            )
        return f'{self.edges} edges on {which} but fewer than two complete pulses yet'


def _point(pulse: tuple[int, int], stamp_position: str) -> int:
    start, end = pulse
    if stamp_position == 'start':
        return start
    if stamp_position == 'end':
        return end
    return (start + end) // 2
