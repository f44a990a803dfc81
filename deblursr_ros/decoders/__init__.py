"""Event message decoders, plain numpy (no ROS import): EventPacket encodings evt3, libcaer_cmp,
libcaer, mono (+ the deprecated trigger) and dvs_msgs/EventArray; encoders for tests and
synthetic bags in ``deblursr_ros.decoders.encode``.

    dec = EventDecoder()              # one per topic: evt3 / libcaer_cmp keep state across calls
    events = dec.decode(msg)          # EVENT_DTYPE, sorted by t, sensor-time ns, p = +1/-1
    events = dec.decode_many(msgs)    # the same for a run of messages, in one pass (faster)
    dec.last_triggers                 # TRIGGER_DTYPE (t, id, edge) of the last call
    dec.counters                      # packets, events, triggers, out_of_bounds, bad_packets

Choices (each pinned by a test in test/ros/test_decoders*.py):
- events outside the header's width x height are dropped and counted
  (``counters.out_of_bounds``), as upstream; a width or height of 0 means unknown: no check;
- trigger words are returned apart from the events (evt3 EXT_TRIGGER: channel id and edge);
- sorting is per call (stable, only when needed: evt3 time can step back on TIME_HIGH jitter);
- a bad packet (truncated word, unknown word type, negative libcaer time, wrong field types)
  raises ``MalformedPacketError`` and leaves the stream state as before it;
- evt3 words before the stream's first TIME_HIGH + TIME_LOW are skipped, as upstream; unlike
  upstream, a TIME_HIGH at the end of one packet still counts when its TIME_LOW starts the next;
- libcaer_cmp time: ``time_base`` (ns) + offset (us) * 1000, settled on the real DAVIS recording.
"""

from __future__ import annotations

from deblursr_ros.decoders.decoder import ENCODINGS, DecoderCounters, EventDecoder
from deblursr_ros.decoders.errors import DecodeError, MalformedPacketError, UnknownEncodingError
from deblursr_ros.decoders.packet import TRIGGER_DTYPE, DecodedPacket

__all__ = [
    'ENCODINGS',
    'TRIGGER_DTYPE',
    'DecodeError',
    'DecodedPacket',
    'DecoderCounters',
    'EventDecoder',
    'MalformedPacketError',
    'UnknownEncodingError',
]
