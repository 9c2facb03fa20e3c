"""Random local models of ch. 7 drawn from the identification's standard errors (Table 7.1).

Each regime's local model eq. 7.5, T'_m = gamma q^-1 / (1 + beta q^-1) N', was fitted with
standard errors on beta and gamma (Table 7.1, kept as ``std`` in ``thesis_ch7_local.yaml``).
:func:`draw_local_models` draws N sets of the three (beta, gamma) pairs from independent
normals around the fitted values: the thesis gives no covariance, and for a first-order fit
beta and gamma are positively correlated (a slower pole with a larger gamma keeps the static
gain), so independent draws spread the static gain gamma / (1 + beta) wider than the fit
would: 7, 7 and 10 % (1 sigma, regimes 1-3) against 5-6 % for gamma alone, the time
constants by 5-8 %. A draw whose local model is
not stable and non-oscillating (-1 < beta < 0) or whose gamma changed sign is rejected and
counted, with the reason, never dropped silently.

A draw is a plant of the ch. 7 Monte Carlo (:mod:`tse_bringup.robustness_ch7`): the
simulator's eq. 7.3 with the drawn local models, the controllers on the nominal ones.

Plain module (no ROS, no simulator).
"""
from __future__ import annotations

import importlib.resources
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from tse_mpc.multimodel import THESIS_CH7_FILE

__all__ = ['LocalModelDraw', 'LocalUncertainty', 'load_local_uncertainty', 'draw_local_models']


@dataclass(frozen=True)
class LocalUncertainty:
    """Fitted (beta, gamma) of every regime and their standard errors (eq. 7.5, t_s in s)."""

    names: tuple[str, ...]
    beta: tuple[float, ...]
    gamma: tuple[float, ...]
    beta_std: tuple[float, ...]
    gamma_std: tuple[float, ...]
    ts_s: float


@dataclass(frozen=True)
class LocalModelDraw:
    """One draw: (beta, gamma) per regime, or the reason it was rejected.

    ``gains`` (degC/rpm) and ``time_constants_s`` are the drawn local models' static gains
    gamma / (1 + beta) and time constants -t_s / ln(-beta); NaN for a rejected draw."""

    index: int
    beta: tuple[float, ...]
    gamma: tuple[float, ...]
    rejected: str = ''

    def gains(self) -> tuple[float, ...]:
        return tuple(g / (1.0 + b) if not self.rejected else math.nan
                     for b, g in zip(self.beta, self.gamma))

    def time_constants_s(self, ts_s: float) -> tuple[float, ...]:
        return tuple(-ts_s / math.log(-b) if not self.rejected else math.nan
                     for b in self.beta)


def load_local_uncertainty(path: str | Path | None = None) -> LocalUncertainty:
    """The ``armax`` and ``std`` entries of a ``tse-multimodel/1`` file (default: the shipped
    Table 7.1 file).

    Raises ValueError naming the file and the regime when a value or its ``std`` is missing or
    not a finite number (a standard error must be >= 0), or the file cannot be read.
    """
    if path is None:
        path = Path(str(importlib.resources.files('tse_mpc') / 'models' / THESIS_CH7_FILE))
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f'{path}: cannot read the multimodel file: {exc}') from exc
    if not isinstance(data, dict):
        raise ValueError(f'{path}: not a tse-multimodel/1 mapping')
    names, beta, gamma, sb, sg = [], [], [], [], []
    for i, reg in enumerate(data.get('regimes') or []):
        name = str(reg.get('name', f'regime {i + 1}'))
        armax, std = reg.get('armax') or {}, reg.get('std') or {}
        for key, table in (('beta', armax), ('gamma', armax)):
            if not _finite(table.get(key)):
                raise ValueError(f'{path}: regime {name}: armax.{key} must be a finite number')
        for key in ('beta', 'gamma'):
            if not (_finite(std.get(key)) and float(std[key]) >= 0.0):
                raise ValueError(f'{path}: regime {name}: std.{key} must be a number >= 0 '
                                 f'(the robustness draws need the standard errors)')
        names.append(name)
        beta.append(float(armax['beta']))
        gamma.append(float(armax['gamma']))
        sb.append(float(std['beta']))
        sg.append(float(std['gamma']))
    if not names:
        raise ValueError(f'{path}: no regimes')
    return LocalUncertainty(tuple(names), tuple(beta), tuple(gamma), tuple(sb), tuple(sg),
                            float(data.get('ts', 4.0)))


def draw_local_models(unc: LocalUncertainty, n: int, rng: np.random.Generator
                      ) -> list[LocalModelDraw]:
    """``n`` draws of every regime's (beta, gamma) around the fit, accepted or rejected."""
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f'n must be an integer >= 1, got {n!r}')
    out = []
    for k in range(n):
        beta = rng.normal(unc.beta, unc.beta_std)
        gamma = rng.normal(unc.gamma, unc.gamma_std)
        why = _rejection(unc.names, beta, gamma, unc.gamma)
        out.append(LocalModelDraw(k, tuple(float(b) for b in beta),
                                  tuple(float(g) for g in gamma), why))
    return out


def _rejection(names: Sequence[str], beta: np.ndarray, gamma: np.ndarray,
               gamma_fit: Sequence[float]) -> str:
    for name, b, g, g0 in zip(names, beta, gamma, gamma_fit):
        if not -1.0 < b < 0.0:
            return f'{name}: beta {b:.4f} outside (-1, 0) (unstable or oscillating)'
        if g * g0 <= 0.0:
            return f'{name}: gamma {g:.5f} changed sign'
    return ''


def _finite(value: object) -> bool:
    try:
        return math.isfinite(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False
