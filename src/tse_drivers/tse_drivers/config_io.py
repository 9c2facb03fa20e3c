"""Shared helpers of the YAML configuration files of the bridges (tag table, register map)."""
from __future__ import annotations

import importlib.resources
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from tse_drivers.interface import DriverConfigError

__all__ = ['read_yaml', 'packaged_config', 'check_keys', 'get_float', 'get_str', 'get_int']


def packaged_config(name: str) -> Path:
    """Path of ``tse_drivers/config/<name>.yaml`` (package data)."""
    return Path(str(importlib.resources.files('tse_drivers') / 'config' / f'{name}.yaml'))


def read_yaml(ref: str | Path) -> tuple[Any, Path]:
    """Parse a YAML file given by path, or by the name of a packaged config (no suffix)."""
    path = Path(ref)
    if not path.suffix and not path.exists():
        path = packaged_config(str(ref))
    try:
        text = path.read_text()
    except FileNotFoundError as exc:
        raise DriverConfigError(f'configuration file {path} not found') from exc
    try:
        return yaml.safe_load(text), path
    except yaml.YAMLError as exc:
        raise DriverConfigError(f'{path}: invalid YAML: {exc}') from exc


def check_keys(where: str, data: Any, allowed: set[str], required: set[str] = frozenset()
               ) -> Mapping[str, Any]:
    """``data`` must be a mapping with keys in ``allowed`` and every key of ``required``."""
    if not isinstance(data, Mapping):
        raise DriverConfigError(f'{where} must be a mapping, got {type(data).__name__}')
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise DriverConfigError(f'{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}')
    missing = sorted(required - set(data))
    if missing:
        raise DriverConfigError(f'{where}: missing key(s) {missing}')
    return data


def get_float(where: str, data: Mapping[str, Any], key: str, default: float | None = None
              ) -> float:
    """A finite float ``data[key]`` (ints accepted)."""
    if key not in data:
        if default is None:
            raise DriverConfigError(f'{where}: missing key {key!r}')
        return default
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise DriverConfigError(f'{where}.{key} must be a finite number, got {v!r}')
    return float(v)


def get_int(where: str, data: Mapping[str, Any], key: str, default: int | None = None) -> int:
    """An integer ``data[key]``."""
    if key not in data:
        if default is None:
            raise DriverConfigError(f'{where}: missing key {key!r}')
        return default
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise DriverConfigError(f'{where}.{key} must be an integer, got {v!r}')
    return v


def get_str(where: str, data: Mapping[str, Any], key: str, default: str | None = None) -> str:
    """A string ``data[key]``."""
    if key not in data:
        if default is None:
            raise DriverConfigError(f'{where}: missing key {key!r}')
        return default
    v = data[key]
    if not isinstance(v, str):
        raise DriverConfigError(f'{where}.{key} must be a string, got {v!r}')
    return v
