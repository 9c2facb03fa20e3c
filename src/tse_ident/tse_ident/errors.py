"""Exceptions raised by the identification toolbox.

Bad data are ``ValueError`` subclasses (the caller can fix the input); estimation that
cannot proceed on valid data is a ``RuntimeError`` subclass.
"""

from __future__ import annotations

__all__ = [
    'ConversionError',
    'DataError',
    'GapError',
    'IdentificationError',
    'MissingChannelError',
    'NaNRunError',
    'NonMonotonicTimeError',
    'RecordTooShortError',
]


class DataError(ValueError):
    """A record cannot be used as given."""


class MissingChannelError(DataError):
    """A requested topic or column is not in the record."""


class NonMonotonicTimeError(DataError):
    """Time stamps do not strictly increase."""


class GapError(DataError):
    """Samples are missing for longer than the allowed gap."""


class NaNRunError(DataError):
    """A channel holds NaN/inf for longer than the allowed run."""


class RecordTooShortError(DataError):
    """Too few samples for the requested operation."""


class IdentificationError(RuntimeError):
    """The estimator cannot produce a model (e.g. input not persistently exciting)."""


class ConversionError(ValueError):
    """A model cannot be converted (e.g. d2c of a pole on the negative real axis)."""
