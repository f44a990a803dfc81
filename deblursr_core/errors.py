"""The exception tree of deblursr_core: every error is a ValueError that says what was expected,
what was found, and what to do."""

from __future__ import annotations

__all__ = [
    'CheckpointError',
    'ConfigError',
    'DeblurSRError',
    'EventError',
    'InputError',
    'ModelNotAvailableError',
]


class DeblurSRError(ValueError):
    """Base of every error raised by deblursr_core."""


class InputError(DeblurSRError):
    """A blurry frame, exposure or timestamp array that the library cannot use."""


class EventError(InputError):
    """An event array that is not an EVENT_DTYPE array, not sorted, or outside the image."""


class ConfigError(DeblurSRError):
    """A model configuration with an unknown key or an invalid value."""


class CheckpointError(DeblurSRError):
    """A checkpoint file that is missing, unreadable or inconsistent with its configuration."""


class ModelNotAvailableError(CheckpointError):
    """A shipped model was asked for, but no trained checkpoint ships yet."""
