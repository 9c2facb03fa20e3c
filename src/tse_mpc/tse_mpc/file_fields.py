"""Checked fields of the YAML files the controllers read (model files, soft-sensor files).

Every check names the key path of the offending entry (``channels[1].den``,
``melt_index.covariance``) and raises the file format's own error class, so a user sees
which file, which entry and why. :func:`tse_mpc.model_file.load_model_file` and
:func:`tse_mpc.soft_sensor.load_soft_sensor_file` build on it.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml

__all__ = ['FieldChecks', 'load_checked_yaml']

T = TypeVar('T')


def load_checked_yaml(path: Path, from_dict: Callable[[Any], T],
                      error: type[Exception]) -> T:
    """Read the YAML file ``path`` and build it with ``from_dict``; every failure (not
    YAML, or a schema error of ``from_dict``, which raises ``error``) becomes ``error``
    with the file's path in front of the message."""
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except yaml.YAMLError as exc:
        raise error(f'{path}: not valid YAML: {exc}') from None
    try:
        return from_dict(data)
    except error as exc:
        raise error(f'{path}: {exc}') from None


class FieldChecks:
    """The checks, raising ``error(f'{key}: {message}')``.

    Parameters
    ----------
    error : type
        A ``ValueError`` subclass: the file format's error.
    root : str
        The key path of the top level (its missing keys are named without a prefix).
    """

    def __init__(self, error: type[ValueError], root: str = '<root>') -> None:
        self.error = error
        self.root = root

    def err(self, key: str, msg: str) -> ValueError:
        """The error for entry ``key``."""
        return self.error(f'{key}: {msg}')

    def build(self, key: str, fn, *args: Any, **kwargs: Any) -> Any:
        """``fn(*args, **kwargs)`` (a dataclass checking itself), its error prefixed with
        the key path of the entry it was built from."""
        try:
            return fn(*args, **kwargs)
        except self.error as exc:
            raise self.error(f'{key}.{exc}') from None

    def number(self, key: str, value: Any) -> float:
        """A finite number (not a bool)."""
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer,
                                                             np.floating)):
            raise self.err(key, f'expected a number, got {value!r}')
        out = float(value)
        if not math.isfinite(out):
            raise self.err(key, f'must be finite, got {out!r}')
        return out

    def text(self, key: str, value: Any, empty: bool = False) -> str:
        """A string, non-empty unless ``empty``."""
        if not isinstance(value, str) or (not empty and not value.strip()):
            raise self.err(key, f'expected a {"" if empty else "non-empty "}string, got '
                           f'{value!r}')
        return value

    def mapping(self, key: str, value: Any, allowed: Sequence[str], required: Sequence[str]
                ) -> Mapping[str, Any]:
        """A mapping with only ``allowed`` keys and every ``required`` one."""
        if not isinstance(value, Mapping):
            raise self.err(key, f'expected a mapping, got {type(value).__name__}')
        unknown = set(map(str, value)) - set(allowed)
        if unknown:
            raise self.err(key, f'unknown key(s) {sorted(unknown)}; allowed {list(allowed)}')
        for req in required:
            if req not in value:
                raise self.err(f'{key}.{req}' if key != self.root else req, 'missing')
        return value
