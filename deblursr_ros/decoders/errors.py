"""The errors of the event decoders: every one is a ``ValueError`` (through ``DeblurSRError``)
whose message names the bad value and says what to do."""

from __future__ import annotations

from deblursr_core.errors import DeblurSRError

__all__ = ['DecodeError', 'EncodeError', 'MalformedPacketError', 'UnknownEncodingError']


class DecodeError(DeblurSRError):
    """An event message that cannot be decoded; the decoder that raised it stays usable."""


class UnknownEncodingError(DecodeError):
    """An EventPacket whose ``encoding`` names no decoder here."""


class MalformedPacketError(DecodeError):
    """A packet whose bytes break the encoding: a truncated word, an unknown word type, a bad
    timestamp. Nothing of it is decoded and the stream state is left as it was before it."""


class EncodeError(DeblurSRError):
    """Events that an encoding cannot represent (times off its clock grid or range, coordinates
    wider than its fields)."""
