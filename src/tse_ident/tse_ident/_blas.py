"""Run the estimators with single-threaded OpenBLAS.

The estimators work on tall, thin matrices (N x p with p < 50) where BLAS threads bring
nothing and, on a loaded 2-core machine, spin: an ARMAX fit measured 4 ms with one thread
and up to 0.8 s with the default pool. ``threadpoolctl`` is not in the environment, so the
OpenBLAS copies already loaded by numpy and scipy are found in ``/proc/self/maps`` and
their ``*_set_num_threads`` entry points are called through ctypes. Elsewhere (no
/proc, other BLAS) this is a no-op.
"""

from __future__ import annotations

import ctypes
import functools
import threading
from collections.abc import Callable
from typing import TypeVar

__all__ = ['single_threaded_blas']

_T = TypeVar('_T')
_LOCK = threading.Lock()
_DEPTH = 0
_SAVED: list[int] = []
_LIBS: list[tuple[Callable, Callable]] | None = None
_NAMES = (('scipy_openblas_set_num_threads64_', 'scipy_openblas_get_num_threads64_'),
          ('scipy_openblas_set_num_threads', 'scipy_openblas_get_num_threads'),
          ('openblas_set_num_threads64_', 'openblas_get_num_threads64_'),
          ('openblas_set_num_threads', 'openblas_get_num_threads'))


def _find() -> list[tuple[Callable, Callable]]:
    found = []
    try:
        with open('/proc/self/maps') as fh:
            paths = {f[-1] for f in (line.split() for line in fh)
                     if len(f) >= 6 and 'openblas' in f[-1].rsplit('/', 1)[-1].lower()
                     and '.so' in f[-1]}
    except OSError:
        return found
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for set_name, get_name in _NAMES:
            try:
                setter, getter = getattr(lib, set_name), getattr(lib, get_name)
            except AttributeError:
                continue
            setter.argtypes = [ctypes.c_int]
            setter.restype = None
            getter.argtypes = []
            getter.restype = ctypes.c_int
            found.append((setter, getter))
            break
    return found


def single_threaded_blas(fn: Callable[..., _T]) -> Callable[..., _T]:
    """Decorator: OpenBLAS uses one thread while ``fn`` runs (nesting-safe)."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        global _DEPTH, _LIBS
        with _LOCK:
            if _LIBS is None:
                _LIBS = _find()
            if _DEPTH == 0:
                _SAVED[:] = [getter() for _, getter in _LIBS]
                for setter, _ in _LIBS:
                    setter(1)
            _DEPTH += 1
        try:
            return fn(*args, **kwargs)
        finally:
            with _LOCK:
                _DEPTH -= 1
                if _DEPTH == 0:
                    for (setter, _), n in zip(_LIBS, _SAVED):
                        setter(n)
    return wrapper
