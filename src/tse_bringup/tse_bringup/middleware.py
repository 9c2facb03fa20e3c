"""Middleware set-up: keep every DDS participant of the workspace on loopback.

Fast DDS reads the XML profile named by ``FASTRTPS_DEFAULT_PROFILES_FILE`` when a participant
is created. When the variable names a file that does not exist, Fast DDS silently falls back to
its builtin transports on every interface, so :func:`configure_middleware` refuses to go on.
"""
from __future__ import annotations

import importlib.resources
import os
from collections.abc import MutableMapping
from pathlib import Path

__all__ = [
    'PROFILE_ENV', 'MiddlewareConfigError', 'loopback_profile_path', 'configure_middleware',
    'middleware_env',
]

PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
RMW_ENV = 'RMW_IMPLEMENTATION'
RMW_FASTRTPS = 'rmw_fastrtps_cpp'


class MiddlewareConfigError(RuntimeError):
    """The DDS profile is missing or the middleware is not the one the profile is for."""


def loopback_profile_path() -> Path:
    """Path of the shipped loopback-only Fast DDS profile (package data of tse_bringup)."""
    path = Path(str(importlib.resources.files('tse_bringup') / 'config' / 'fastdds_loopback.xml'))
    if not path.is_file():
        raise MiddlewareConfigError(f'shipped DDS profile missing: {path}')
    return path


def configure_middleware(env: MutableMapping[str, str] | None = None) -> Path:
    """Point Fast DDS at the loopback profile unless the user named another, which must exist.

    Parameters
    ----------
    env : mutable mapping, optional
        Environment to check and complete (default ``os.environ``, which must be configured
        before ``rclpy.init``).

    Returns
    -------
    Path
        The profile file in force.

    Raises
    ------
    MiddlewareConfigError
        ``FASTRTPS_DEFAULT_PROFILES_FILE`` names a missing file, or ``RMW_IMPLEMENTATION`` is
        set to another middleware (the profile would then not apply).
    """
    env = os.environ if env is None else env
    named = env.get(PROFILE_ENV, '')
    if named:
        path = Path(named)
        if not path.is_file():
            raise MiddlewareConfigError(
                f'{PROFILE_ENV}={named} does not exist; refusing to start because Fast DDS '
                'would silently fall back to all network interfaces')
    else:
        path = loopback_profile_path()
        env[PROFILE_ENV] = str(path)
    rmw = env.setdefault(RMW_ENV, RMW_FASTRTPS)
    if rmw != RMW_FASTRTPS:
        raise MiddlewareConfigError(
            f'{RMW_ENV}={rmw}: the workspace ships a Fast DDS profile only; use {RMW_FASTRTPS}')
    return path


def middleware_env(base: MutableMapping[str, str] | None = None,
                   domain_id: int | None = None) -> dict[str, str]:
    """A copy of ``base`` (default ``os.environ``) configured for child processes."""
    env = dict(os.environ if base is None else base)
    configure_middleware(env)
    # Our matrices are small: a BLAS thread pool only spins against the other nodes on 2 cores.
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    if domain_id is not None:
        if not 0 <= domain_id <= 232:
            raise ValueError(f'domain_id must be in 0..232, got {domain_id}')
        env['ROS_DOMAIN_ID'] = str(domain_id)
    return env
