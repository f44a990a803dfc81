"""Event message decoders, plain numpy (no ROS import): EventPacket encodings evt3, libcaer_cmp,
libcaer, mono (+ the deprecated trigger) and dvs_msgs/EventArray; encoders for tests and
synthetic bags in ``deblursr_ros.decoders.encode``."""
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
