"""Which clock the event times live in, and the offset from the event clock to the frames' clock.
Plain Python, no ROS.

Drivers disagree: libcaer_driver puts the ROS time of its last time reset into
``EventPacket.time_base``, so decoded event times and its frames' stamps share one clock (close
to ROS time), and rpg_dvs_ros stamps everything in one clock too. metavision_driver leaves
``time_base = 0``: decoded evt3 times are SENSOR time (seconds since the sensor started) while
the packets' header stamps, and the stamps of a frame camera beside it, are ROS time.

``event_clock``:
- ``sensor``: frames, ~/exposure and outputs are in the decoded event times (offset 0);
- ``header``: they are in the event packets' header clock. The offset (header - event) is
  estimated per stream from each packet's header stamp and its first event time: a stamp is
  taken when the host has the packet, so ``stamp - t_first`` is the offset plus a latency that
  is never negative, and its minimum over packets is the offset plus the smallest latency. The
  estimate follows a lower delay at once and rises by at most ``DRIFT_RATE`` (100 ppm of event
  time, more than crystal clocks drift) when no packet comes that fast again: it tracks the
  drift of the two clocks either way without following latency spikes;
- ``auto`` (the default): ``sensor`` where the first packet's header stamp and first event time
  agree within ``AGREE_NS`` (1 s), else ``header``.
"""

from __future__ import annotations

__all__ = ['AGREE_NS', 'DRIFT_RATE', 'EVENT_CLOCKS', 'EventClock']

EVENT_CLOCKS: tuple[str, ...] = ('auto', 'sensor', 'header')
AGREE_NS = 1_000_000_000
DRIFT_RATE = 1e-4


class EventClock:
    """The event clock of one stream: ``offset_ns`` maps event time to the frames' clock
    (``frame_time = event_time + offset_ns``)."""

    def __init__(self, mode: str = 'auto') -> None:
        if mode not in EVENT_CLOCKS:
            raise ValueError(f'event_clock must be one of {", ".join(EVENT_CLOCKS)}, got {mode!r}')
        self.mode = mode
        self.reset()

    def reset(self) -> None:
        """Forget the stream (a looped bag, a restarted driver): the next packet decides anew."""
        self.chosen: str | None = 'sensor' if self.mode == 'sensor' else None
        self._estimate_ns: int | None = None  # header - event, as tracked
        self._last_event_ns: int | None = None
        self.delay_ns: int | None = None  # the last packet's header stamp - first event time
        self.packets = 0

    @property
    def ready(self) -> bool:
        """Whether frames can be placed in the event clock yet (header needs one packet)."""
        return self.chosen == 'sensor' or self._estimate_ns is not None

    @property
    def offset_ns(self) -> int:
        """Event clock -> frames' clock; 0 for ``sensor`` (and before the first packet)."""
        if self.chosen != 'header' or self._estimate_ns is None:
            return 0
        return self._estimate_ns

    def observe(self, stamp_ns: int, first_event_ns: int) -> None:
        """One packet: its header stamp and the time of its first decoded event."""
        if stamp_ns == 0:
            return  # no header clock to learn from (a tool that leaves stamps empty)
        delay = int(stamp_ns) - int(first_event_ns)
        self.delay_ns = delay
        self.packets += 1
        if self.chosen is None:
            self.chosen = 'sensor' if abs(delay) <= AGREE_NS else 'header'
        if self.chosen != 'header':
            return
        if self._estimate_ns is None or self._last_event_ns is None:
            self._estimate_ns = delay
        else:
            elapsed = max(0, int(first_event_ns) - self._last_event_ns)
            self._estimate_ns = min(self._estimate_ns + round(elapsed * DRIFT_RATE), delay)
        self._last_event_ns = int(first_event_ns)

    def describe(self) -> str:
        """'event_clock=auto (chose header: ...)', for logs and hints."""
        if self.mode != 'auto':
            return f'event_clock={self.mode}'
        if self.chosen is None:
            return 'event_clock=auto (undecided: no event packet yet)'
        delay = '' if self.delay_ns is None else f'{self.delay_ns / 1e9:.4g} s'
        how = 'within' if self.chosen == 'sensor' else 'more than'
        return (
            f'event_clock=auto (chose {self.chosen}: the packet header stamps are {delay} from '
            f'their event times, {how} 1 s)'
        )
