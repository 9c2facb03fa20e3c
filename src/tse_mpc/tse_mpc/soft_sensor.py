"""Melt-index soft sensor: process-model residuals of T_m and P_m, a regression, a lab bias.

Why residuals (thesis sec. 4.4-4.6, ch. 8)
------------------------------------------
The melt index and the viscosity of the melt leave their mark on the die melt temperature
and pressure: a stiffer melt (lower MI, higher viscosity eta) dissipates more heat and needs
more pressure to pass the die (P_m ~ eta, eq. 4.1-4.7; Fig. 4.3-4.4: higher MI -> lower T_m
and P_m, log-log). But the screw speed N and the feed rate F move T_m and P_m as well, as
much as a grade change does (``thesis_ch6``: +10 rpm about +1.3 degC, +1 kg/h about
+45 psi at steady state), and with dynamics (dead times 56 s and 24 s on F). A static
regression of ln MI on T_m and P_m would read every speed or feed move as a change of
material. So this module runs the 2x2 process model the MPC uses (a ``tse-model/1`` file
with its input transforms, u1 = N^1.8 - N0^1.8 and F - F0, the N^-0.2 path of P_m where the
file carries it, and its dead times), driven by the *measured* N and F, and regresses on
what the model does not explain:

.. math::

    r_T(k) = \\bar T_m(k) - \\hat T_m(k), \\qquad r_P(k) = \\bar P_m(k) - \\hat P_m(k),

with :math:`\\bar T_m, \\bar P_m` the mean of the samples received in the tick
``(t_k - t_s, t_k]`` and :math:`\\hat T_m, \\hat P_m` the model's output in engineering units
(nominal + deviation). With the material at the model's reference both residuals are zero
whatever N and F do; what remains is the material (and unmodelled disturbances: drifts,
heater cycles, which the lab bias below absorbs when they are slow). Then

.. math::

    \\ln \\widehat{MI} = c_0 + a_T r_T + a_P r_P + b, \\qquad
    \\ln \\hat\\eta = d_0 + e_T r_T + e_P r_P + \\kappa b,

:math:`c_0, a_T, a_P` (and :math:`d_0, e_T, e_P`) fitted by least squares on lab samples
(:mod:`tse_ident.soft_sensor_fit`, which runs this module's :class:`ResidualTracker`: the
same computation). :math:`b` is the lab bias (ln units), :math:`\\kappa = d\\ln\\eta/d\\ln MI`
of the lab pairs (the file's ``viscosity.per_ln_melt_index``): one bias for both, because an
offset that the residuals do not explain is one of the material, and viscosity follows MI by
the material law; the lab's viscosity is used by the fit, not online (keep it simple).

Uncertainty
-----------
1-sigma in ln units from the regression, for regressor :math:`x = [1, r_T, r_P]`:
:math:`\\sigma^2 = x^T \\Sigma_\\beta x + s^2` (parameter covariance and residual variance;
``s`` contains the lab's own repeatability, so the figure is conservative). The published
MI std is :math:`\\widehat{MI}\\,\\sigma`. While the estimate holds, sigma grows as
:math:`\\sqrt{\\sigma_0^2 + (g\\,t_{hold}/60)^2}` with ``g = hold_sigma_growth_per_min``
(default 0.02 ln units per minute, an assumption: the thesis gives no figure; a blend
change moves ln MI by up to ln(4.9/1.2) = 1.4 within minutes, a 10 min hold adds 0.2).

Bias from delayed lab results, aligned to the sample window
-----------------------------------------------------------
The lab result arrives ~20 min after its container was filled (``sample_start_s`` to
``sample_end_s``), so it is compared with what the sensor estimated *then*, never with the
estimate at its arrival. A history of ``(t, ln MI estimate without bias, valid)`` of
``history_s`` (default 2 h: 20 min delay + container + margin) holds every tick. On a result

.. math::

    e = \\ln MI_{lab} - (\\overline{\\ln\\widehat{MI}_0}[start, end] + b), \\qquad
    b \\leftarrow b + g_b\\, e

with :math:`g_b` = ``bias_gain`` in [0, 1] (default 0.5) and :math:`\\widehat{MI}_0` the
bias-free estimate over the ticks whose averaging interval overlaps the window (at least
:data:`MIN_WINDOW_COVERAGE` of them valid). The mean uses the
*current* bias rather than the bias reported at sample time: with results in flight (a
sample taken before the previous result arrived) the reported one would count the same
offset twice; with no update in between both are equal. Rejected and counted with a
reason: no MI (NaN), a window older than the history or in its future, a window with no
valid estimate, a repeated window, and an outlier :math:`|e| >` ``outlier_limit_ln``
(0.25). Three outliers in a row set the status ``suspect``: the model or the bias is wrong
(a new grade outside the fit), and nothing but ``~/reset_bias``, a wider limit or a refit
brings the sensor back.

Holds
-----
An input that is missing (never received), stale (older than ``stale_timeout_s``), NaN/inf
or outside its plausibility band holds the estimate at its last value (the bias-free part;
a bias update still shows), with status ``hold: <input>: <why>`` (all bad inputs, ``; ``
between them), sigma growing as above. The process model keeps running on the last good N
and F (a hold of N or F), so it resumes with them when the input recovers. For
``warmup_s`` after the model starts (at rest under the first good N and F: exact for a
plant at rest, otherwise a transient of a few of the slowest time constants: 99 s for
T_m <- F plus its 56 s dead time in ``thesis_ch6``) the estimate is published with status
``warmup: ...`` and kept out of the bias update and the fit. A clock that jumps back (a
sim restart) restarts the model and clears the history.

The soft-sensor file (schema ``tse-soft-sensor/1``)
---------------------------------------------------
::

    schema: tse-soft-sensor/1
    name: soft_sensor_thesis_ch6
    description: free text
    ts: 1.0                                  # s, the tick the residuals were computed at
    process_model: {name: thesis_ch6, file: thesis_ch6}   # tse-model/1 name, file or path
    regressors: [1, r_T, r_P]                # fixed; r_T in degC, r_P in the model's P unit
    melt_index:                              # ln(MI / (g/10 min)) = c0 + a_T r_T + a_P r_P
      coefficients: [c0, a_T, a_P]
      covariance: [[...], [...], [...]]      # 3x3, of the coefficients
      residual_sigma: 0.03                   # ln units
      r_squared: 0.97
      samples: 24
    viscosity:                               # optional (null): ln(eta / (Pa*s)) at 48 s^-1
      coefficients: [d0, e_T, e_P]
      covariance: [[...], [...], [...]]
      residual_sigma: 0.02
      r_squared: 0.97
      samples: 24
      per_ln_melt_index: -0.55               # kappa: share of the MI bias, d ln eta / d ln MI
    provenance: {record: ..., samples: 24, r_squared: 0.97, date: '2025-01-01T00:00:00Z'}

Plain Python and numpy: no rclpy import (the node :mod:`tse_mpc.soft_sensor_node` is a thin
adapter).
"""
from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from tse_bringup.lab_result import LabResult
from .file_fields import FieldChecks, load_checked_yaml
from .lti_model import discretise
from .model_file import load_model_file, ModelSpec, models_dir

__all__ = [
    'SCHEMA', 'SIGNALS', 'REGRESSORS', 'MIN_WINDOW_COVERAGE', 'SoftSensorFileError',
    'Regression', 'SoftSensorModel', 'SoftSensorSettings', 'TickAverager', 'TickRecord',
    'bin_record', 'ResidualStep', 'ResidualTracker', 'ResidualSeries', 'compute_residuals',
    'window_mask', 'SoftSensorEstimate', 'LabUpdate', 'SoftSensor',
    'soft_sensor_from_dict', 'soft_sensor_to_dict', 'load_soft_sensor_file',
    'save_soft_sensor_file', 'resolve_soft_sensor_path', 'load_process_model',
    'DEFAULT_SOFT_SENSOR_FILE',
]

SCHEMA = 'tse-soft-sensor/1'
#: The four inputs, in the order of every tuple of this module (process-model names).
SIGNALS = ('melt_temperature', 'melt_pressure', 'screw_speed', 'feed_rate')
_UNITS = ('degC', 'psi', 'rpm', 'kg/h')
#: The regressors, in coefficient order.
REGRESSORS = ('1', 'r_T', 'r_P')
#: A lab window needs at least this fraction of its ticks with a valid estimate (the bias
#: update) or residual (the fit).
MIN_WINDOW_COVERAGE = 0.5
#: Name of the shipped soft-sensor file (``models/soft_sensor_thesis_ch6.yaml``).
DEFAULT_SOFT_SENSOR_FILE = 'soft_sensor_thesis_ch6'
_OUTLIERS_SUSPECT = 3
_TIME_TOL = 1e-6
_INPUT_SET = frozenset(SIGNALS[2:])


class SoftSensorFileError(ValueError):
    """A soft-sensor file or mapping violates ``tse-soft-sensor/1``; the message names the
    key path (and the file)."""


_CHECKS = FieldChecks(SoftSensorFileError)
_err = _CHECKS.err
_number = _CHECKS.number
_text = _CHECKS.text


# -- the file ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Regression:
    """One fitted regression ``ln y = beta . [1, r_T, r_P]`` with its statistics.

    Parameters
    ----------
    coefficients : tuple of 3 float
        ``(c0, a_T, a_P)``: ln units, ln units per degC, ln units per psi (the process
        model's output units).
    covariance : tuple of 3 tuples of 3 float
        Covariance of the coefficients (symmetric, positive semi-definite).
    residual_sigma : float
        Standard deviation of the fit's residuals, ln units (>= 0).
    r_squared : float
        Coefficient of determination of the fit (<= 1).
    samples : int
        Lab samples the fit used (>= 1).

    Raises
    ------
    SoftSensorFileError
        Wrong shapes, non-finite values, an asymmetric or indefinite covariance.
    """

    coefficients: tuple[float, ...]
    covariance: tuple[tuple[float, ...], ...]
    residual_sigma: float
    r_squared: float
    samples: int

    def __post_init__(self) -> None:
        c = self.coefficients
        if not isinstance(c, (list, tuple, np.ndarray)) or len(c) != 3:
            raise _err('coefficients', f'expected 3 numbers {list(REGRESSORS)}, got {c!r}')
        coeffs = tuple(_number(f'coefficients[{i}]', v) for i, v in enumerate(c))
        cov = self.covariance
        if not isinstance(cov, (list, tuple, np.ndarray)) or len(cov) != 3 or any(
                not isinstance(row, (list, tuple, np.ndarray)) or len(row) != 3 for row in cov):
            raise _err('covariance', f'expected a 3x3 list of lists, got {cov!r}')
        rows = tuple(tuple(_number(f'covariance[{i}][{j}]', v) for j, v in enumerate(row))
                     for i, row in enumerate(cov))
        m = np.array(rows)
        scale = max(float(np.max(np.abs(m))), 1e-300)
        if np.max(np.abs(m - m.T)) > 1e-9 * scale:
            raise _err('covariance', 'must be symmetric')
        if np.min(np.linalg.eigvalsh(0.5 * (m + m.T))) < -1e-9 * scale:
            raise _err('covariance', 'must be positive semi-definite')
        sigma = _number('residual_sigma', self.residual_sigma)
        if sigma < 0.0:
            raise _err('residual_sigma', f'must be >= 0, got {sigma}')
        r2 = _number('r_squared', self.r_squared)
        if r2 > 1.0 + 1e-12:
            raise _err('r_squared', f'must be <= 1, got {r2}')
        if isinstance(self.samples, bool) or not isinstance(self.samples, (int, np.integer)) \
                or self.samples < 1:
            raise _err('samples', f'expected an integer >= 1, got {self.samples!r}')
        object.__setattr__(self, 'coefficients', coeffs)
        object.__setattr__(self, 'covariance', rows)
        object.__setattr__(self, 'residual_sigma', sigma)
        object.__setattr__(self, 'r_squared', r2)
        object.__setattr__(self, 'samples', int(self.samples))
        object.__setattr__(self, '_beta', np.array(coeffs))
        object.__setattr__(self, '_cov', m)

    def predict(self, r_t: float, r_p: float) -> tuple[float, float]:
        """``(ln value, 1-sigma in ln units)`` at the residuals ``r_t`` (degC), ``r_p``."""
        x = np.array([1.0, r_t, r_p])
        var = float(x @ self._cov @ x) + self.residual_sigma ** 2
        return float(self._beta @ x), math.sqrt(max(var, 0.0))


@dataclass(frozen=True)
class SoftSensorModel:
    """A ``tse-soft-sensor/1`` file (see the module docstring).

    Parameters
    ----------
    name : str
    ts : float
        Tick of the residual computation the coefficients were fitted at, s (> 0).
    process_model_name : str
        ``name`` of the ``tse-model/1`` process model the residuals came from.
    process_model_file : str
        Where to find it: a shipped model name or a path.
    melt_index : Regression
    viscosity : Regression or None
        None when the lab measured no viscosity.
    viscosity_per_ln_melt_index : float
        ``kappa = d ln eta / d ln MI`` (share of the MI bias the viscosity takes).
    provenance : mapping
        Needs ``record`` (str), ``samples`` (int), ``r_squared`` (number), ``date`` (str);
        other keys are kept.
    description : str
    """

    name: str
    ts: float
    process_model_name: str
    process_model_file: str
    melt_index: Regression
    viscosity: Regression | None = None
    viscosity_per_ln_melt_index: float = 0.0
    provenance: Mapping[str, Any] = field(default_factory=dict)
    description: str = ''

    def __post_init__(self) -> None:
        _text('name', self.name)
        ts = _number('ts', self.ts)
        if ts <= 0.0:
            raise _err('ts', f'must be > 0, got {ts}')
        object.__setattr__(self, 'ts', ts)
        _text('process_model.name', self.process_model_name)
        _text('process_model.file', self.process_model_file)
        if not isinstance(self.melt_index, Regression):
            raise _err('melt_index', 'expected a Regression')
        if self.viscosity is not None and not isinstance(self.viscosity, Regression):
            raise _err('viscosity', 'expected a Regression or None')
        object.__setattr__(self, 'viscosity_per_ln_melt_index', _number(
            'viscosity.per_ln_melt_index', self.viscosity_per_ln_melt_index))
        _text('description', self.description, empty=True)
        p = self.provenance
        if not isinstance(p, Mapping):
            raise _err('provenance', 'expected a mapping')
        for key in ('record', 'samples', 'r_squared', 'date'):
            if key not in p:
                raise _err(f'provenance.{key}', 'missing')
        _text('provenance.record', p['record'])
        _text('provenance.date', p['date'])
        if isinstance(p['samples'], bool) or not isinstance(p['samples'], int) \
                or p['samples'] < 1:
            raise _err('provenance.samples', f'expected an integer >= 1, got {p["samples"]!r}')
        _number('provenance.r_squared', p['r_squared'])


_TOP_KEYS = ('schema', 'name', 'description', 'ts', 'process_model', 'regressors',
             'melt_index', 'viscosity', 'provenance')
_REG_KEYS = ('coefficients', 'covariance', 'residual_sigma', 'r_squared', 'samples')


_mapping = _CHECKS.mapping


def _regression(key: str, raw: Any, extra: tuple[str, ...] = ()) -> Regression:
    m = _mapping(key, raw, _REG_KEYS + extra, _REG_KEYS + extra)
    return _CHECKS.build(key, Regression, **{k: m[k] for k in _REG_KEYS})


def soft_sensor_from_dict(data: Mapping[str, Any]) -> SoftSensorModel:
    """Build a :class:`SoftSensorModel` from a parsed ``tse-soft-sensor/1`` mapping.

    Raises
    ------
    SoftSensorFileError
        Wrong schema, missing or unknown keys, non-finite values; the message names the key.
    """
    top = _mapping('<root>', data, _TOP_KEYS,
                   ('schema', 'name', 'ts', 'process_model', 'melt_index', 'provenance'))
    if top['schema'] != SCHEMA:
        raise _err('schema', f'expected {SCHEMA!r}, got {top["schema"]!r}')
    if 'regressors' in top and [str(r) for r in (top['regressors'] or [])] != list(REGRESSORS):
        raise _err('regressors', f'expected {list(REGRESSORS)}, got {top["regressors"]!r}')
    proc = _mapping('process_model', top['process_model'], ('name', 'file'), ('name', 'file'))
    mi = _regression('melt_index', top['melt_index'])
    visc_raw = top.get('viscosity')
    visc, kappa = None, 0.0
    if visc_raw is not None:
        visc = _regression('viscosity', visc_raw, ('per_ln_melt_index',))
        kappa = visc_raw['per_ln_melt_index']
    provenance = top['provenance']
    if not isinstance(provenance, Mapping):
        raise _err('provenance', f'expected a mapping, got {type(provenance).__name__}')
    return SoftSensorModel(name=top['name'], ts=top['ts'], process_model_name=proc['name'],
                           process_model_file=proc['file'], melt_index=mi, viscosity=visc,
                           viscosity_per_ln_melt_index=kappa, provenance=dict(provenance),
                           description=top.get('description') or '')


def _reg_dict(reg: Regression) -> dict[str, Any]:
    return {'coefficients': list(reg.coefficients),
            'covariance': [list(row) for row in reg.covariance],
            'residual_sigma': reg.residual_sigma, 'r_squared': reg.r_squared,
            'samples': reg.samples}


def soft_sensor_to_dict(model: SoftSensorModel) -> dict[str, Any]:
    """Plain ``tse-soft-sensor/1`` mapping (inverse of :func:`soft_sensor_from_dict`)."""
    visc = None
    if model.viscosity is not None:
        visc = {**_reg_dict(model.viscosity),
                'per_ln_melt_index': model.viscosity_per_ln_melt_index}
    return {'schema': SCHEMA, 'name': model.name, 'description': model.description,
            'ts': model.ts,
            'process_model': {'name': model.process_model_name,
                              'file': model.process_model_file},
            'regressors': list(REGRESSORS), 'melt_index': _reg_dict(model.melt_index),
            'viscosity': visc, 'provenance': dict(model.provenance)}


def resolve_soft_sensor_path(path_or_name: str | Path) -> Path:
    """A soft-sensor file from a path or a shipped name (``soft_sensor_thesis_ch6``).

    Raises
    ------
    FileNotFoundError
        Neither a file nor a shipped soft-sensor file.
    """
    candidate = Path(path_or_name).expanduser()
    if candidate.is_file():
        return candidate
    shipped = models_dir() / f'{Path(str(path_or_name)).stem}.yaml'
    if candidate.suffix in ('', '.yaml') and candidate.parent == Path('.') and shipped.is_file():
        return shipped
    raise FileNotFoundError(f'soft-sensor file {str(path_or_name)!r} not found (neither a '
                            f'file nor a shipped name such as {DEFAULT_SOFT_SENSOR_FILE!r})')


def load_soft_sensor_file(path_or_name: str | Path) -> SoftSensorModel:
    """Read and validate a ``tse-soft-sensor/1`` YAML file (path or shipped name).

    Raises
    ------
    FileNotFoundError
    SoftSensorFileError
        Invalid YAML or schema; the message starts with the file and names the key.
    """
    return load_checked_yaml(resolve_soft_sensor_path(path_or_name), soft_sensor_from_dict,
                             SoftSensorFileError)


def save_soft_sensor_file(model: SoftSensorModel, path: str | Path,
                          header: str = '') -> Path:
    """Write ``model`` as YAML (full float precision); ``header`` lines become comments."""
    if not isinstance(model, SoftSensorModel):
        raise TypeError(f'model: expected SoftSensorModel, got {type(model).__name__}')
    path = Path(path)
    text = yaml.safe_dump(soft_sensor_to_dict(model), sort_keys=False,
                          default_flow_style=None, width=96)
    comments = ''.join(f'# {line}'.rstrip() + '\n' for line in header.splitlines())
    path.write_text(comments + text, encoding='utf-8')
    return path


# -- settings ------------------------------------------------------------------------------
@dataclass(frozen=True)
class SoftSensorSettings:
    """Tuning of :class:`SoftSensor` and :class:`ResidualTracker`.

    Parameters
    ----------
    bias_gain : float
        Share of a lab error taken into the bias, [0, 1] (0.5).
    outlier_limit_ln : float
        A lab error larger than this (ln units, > 0) is rejected (0.25, about 28 %).
    stale_timeout_s : float
        An input older than this holds the estimate, s (> 0; 3.0 like the MPC).
    history_s : float
        Length of the estimate history for the lab alignment, s (>= 60; 7200: the lab's
        20 min, the container and a wide margin).
    hold_sigma_growth_per_min : float
        Growth of sigma during a hold, ln units per minute (>= 0; 0.02, an assumption).
    residual_filter_tau_s : float
        First-order filter of the residuals of the published estimate, s (>= 0, 0 = none;
        10 s). The history and the fit use unfiltered residuals.
    warmup_s : float
        After the model starts, its estimates are flagged for this long, s (>= 0; 300).
    plausible_min, plausible_max : tuple of 4 float
        Plausibility band per input in :data:`SIGNALS` order (degC, psi, rpm, kg/h);
        defaults (100, 0, 1, 0.05) to (350, 5000, 1200, 100) (the MPC's T_m and P_m bands;
        N up to the gearbox's 1200 rpm; > 0 for the power transforms).

    Raises
    ------
    ValueError
        A value out of its range, ``plausible_min >= plausible_max``.
    """

    bias_gain: float = 0.5
    outlier_limit_ln: float = 0.25
    stale_timeout_s: float = 3.0
    history_s: float = 7200.0
    hold_sigma_growth_per_min: float = 0.02
    residual_filter_tau_s: float = 10.0
    warmup_s: float = 300.0
    plausible_min: tuple[float, ...] = (100.0, 0.0, 1.0, 0.05)
    plausible_max: tuple[float, ...] = (350.0, 5000.0, 1200.0, 100.0)

    def __post_init__(self) -> None:
        checks = {'bias_gain': (0.0, 1.0, True), 'outlier_limit_ln': (0.0, math.inf, False),
                  'stale_timeout_s': (0.0, math.inf, False), 'history_s': (60.0, math.inf, True),
                  'hold_sigma_growth_per_min': (0.0, math.inf, True),
                  'residual_filter_tau_s': (0.0, math.inf, True),
                  'warmup_s': (0.0, math.inf, True)}
        for name, (lo, hi, closed) in checks.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f'{name}: expected a finite number, got {v!r}')
            if v < lo or v > hi or (not closed and v == lo):
                rng = f'[{lo:g}, {hi:g}]' if closed else f'> {lo:g}'
                raise ValueError(f'{name}: must be {rng}, got {v!r}')
            object.__setattr__(self, name, float(v))
        for name in ('plausible_min', 'plausible_max'):
            v = getattr(self, name)
            if not isinstance(v, (list, tuple)) or len(v) != len(SIGNALS) or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                    for x in v):
                raise ValueError(f'{name}: expected {len(SIGNALS)} finite numbers '
                                 f'{list(SIGNALS)}, got {v!r}')
            object.__setattr__(self, name, tuple(float(x) for x in v))
        lo_b, hi_b = self.plausible_min, self.plausible_max
        for s, a, b, unit in zip(SIGNALS, lo_b, hi_b, _UNITS):
            if not a < b:
                raise ValueError(f'plausible band of {s}: need min < max, got [{a:g}, {b:g}] '
                                 f'{unit}')
        for i in (2, 3):
            if lo_b[i] <= 0.0:
                raise ValueError(f'plausible band of {SIGNALS[i]}: min must be > 0 (power '
                                 f'transforms of the process model), got {lo_b[i]:g}')


# -- per-tick inputs -----------------------------------------------------------------------
class TickAverager:
    """Mean of the samples received since the last tick (the node's T_m and P_m).

    :meth:`take` returns ``(value, stamp)``: the mean of the tick's finite samples (NaN when
    it had samples but none finite) stamped with the arrival of its last sample; a tick
    without samples repeats the previous ``(value, stamp)`` (so the input goes stale after
    ``stale_timeout_s``); ``(nan, None)`` before the first sample. :func:`bin_record` is the
    same rule on a record.
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget everything (the next :meth:`take` is missing until a sample arrives)."""
        self._sum, self._n, self._count, self._stamp = 0.0, 0, 0, None
        self._last: tuple[float, float | None] = (math.nan, None)

    def add(self, value: float, stamp_s: float) -> None:
        """One sample (any float; non-finite ones count but do not enter the mean)."""
        self._count += 1
        self._stamp = float(stamp_s)
        v = float(value)
        if math.isfinite(v):
            self._sum += v
            self._n += 1

    def take(self) -> tuple[float, float | None]:
        """The tick's ``(value, stamp)``; starts the next tick."""
        if self._count:
            value = self._sum / self._n if self._n else math.nan
            self._last = (value, self._stamp)
        self._sum, self._n, self._count = 0.0, 0, 0
        return self._last


@dataclass(frozen=True)
class TickRecord:
    """A record on the soft sensor's ticks (:func:`bin_record`).

    ``t`` (K,) tick times; ``values`` and ``stamps`` (K, 4) in :data:`SIGNALS` order, the
    stamps NaN where a signal was never received yet.
    """

    t: np.ndarray
    values: np.ndarray
    stamps: np.ndarray


def _as_1d(name: str, x: Any, n: int | None = None) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1 or (n is not None and a.shape[0] != n):
        raise ValueError(f'{name}: expected a 1-D array' + (f' of {n} samples' if n else '') +
                         f', got shape {a.shape}')
    return a


def bin_record(t_s: Any, tm: Any, pm: Any, n: Any, f: Any, ts_s: float = 1.0) -> TickRecord:
    """Put a record on ticks ``t_k = t_0 + k ts`` (k >= 0) as the node sees it.

    Tick k holds the samples with ``t_{k-1} < t <= t_k``: T_m and P_m their finite mean
    (:class:`TickAverager`), N and F the last sample; a tick without samples repeats the
    previous value and stamp.

    Parameters
    ----------
    t_s : array (M,)
        Sample times, s, strictly increasing.
    tm, pm, n, f : array (M,)
        T_m (degC), P_m (psi), N (rpm), F (kg/h) at ``t_s``; NaN allowed.
    ts_s : float
        Tick, s (> 0).

    Raises
    ------
    ValueError
        Shapes, non-finite or non-increasing times, fewer than 2 samples.
    """
    t = _as_1d('t_s', t_s)
    if t.size < 2:
        raise ValueError(f't_s: need at least 2 samples, got {t.size}')
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0.0):
        raise ValueError('t_s: time stamps must be finite and strictly increasing')
    if not (math.isfinite(ts_s) and ts_s > 0.0):
        raise ValueError(f'ts_s: must be > 0, got {ts_s!r}')
    cols = [_as_1d(name, x, t.size) for name, x in zip(SIGNALS, (tm, pm, n, f))]
    k = np.ceil((t - t[0]) / ts_s - 1e-9).astype(int)
    k[0] = 0
    n_ticks = int(k[-1]) + 1
    ticks = t[0] + ts_s * np.arange(n_ticks)
    values = np.full((n_ticks, 4), np.nan)
    stamps = np.full((n_ticks, 4), np.nan)
    present = np.zeros(n_ticks, dtype=bool)
    present[k] = True
    last_idx = np.full(n_ticks, -1)
    last_idx[k] = np.arange(t.size)          # the last sample of each tick wins
    for j, col in enumerate(cols):
        if j < 2:
            finite = np.isfinite(col)
            sums = np.bincount(k, weights=np.where(finite, col, 0.0), minlength=n_ticks)
            counts = np.bincount(k, weights=finite.astype(float), minlength=n_ticks)
            with np.errstate(invalid='ignore', divide='ignore'):
                mean = np.where(counts > 0, sums / np.maximum(counts, 1.0), np.nan)
        else:
            mean = np.where(present, col[np.maximum(last_idx, 0)], np.nan)
        values[present, j] = mean[present]
        stamps[present, j] = t[last_idx[present]]
    # carry the last (value, stamp) into ticks without samples
    idx = np.where(present, np.arange(n_ticks), 0)
    idx = np.maximum.accumulate(idx)
    values, stamps = values[idx], stamps[idx]
    return TickRecord(ticks, values, stamps)


# -- residuals -----------------------------------------------------------------------------
@dataclass(frozen=True)
class ResidualStep:
    """One tick of :class:`ResidualTracker`.

    ``r_tm`` (degC), ``r_pm`` (psi) are NaN when a measured output or the model is not
    available; ``model_tm``, ``model_pm`` the model's output (engineering units, NaN before
    the model started). ``valid``: residuals computed from good inputs and past warm-up;
    ``computed``: residuals exist (warm-up included); ``bad``: ``(input, why)`` per bad
    input; ``status``: ``ok``, ``warmup: ...`` or ``hold: ...``.
    """

    time_s: float
    r_tm: float
    r_pm: float
    model_tm: float
    model_pm: float
    valid: bool
    computed: bool
    bad: tuple[tuple[str, str], ...]
    status: str


class ResidualTracker:
    """The process model driven by the measured N and F, and the residuals of T_m and P_m.

    Parameters
    ----------
    process : ModelSpec
        ``tse-model/1`` model with outputs ``melt_temperature``, ``melt_pressure`` and
        inputs ``screw_speed``, ``feed_rate`` (the MPC's file; any extra is refused).
    ts_s : float
        Tick, s: the model is discretised at it (:func:`tse_mpc.lti_model.discretise`, dead
        times as delay states).
    settings : SoftSensorSettings, optional

    Notes
    -----
    Tick k: the model output is :math:`\\hat y(k) = y_0 + C x(k)`, then
    :math:`x(k+1) = A x(k) + B u(k)` with :math:`u(k)` the model inputs of the measured N, F
    at tick k (the last good ones during a hold): :meth:`DiscreteModel.simulate`'s
    convention, so a record made by the model itself has zero residuals. The model starts at
    rest under the first good N and F.

    Raises
    ------
    ValueError
        The model's signals are not the four above.
    """

    def __init__(self, process: ModelSpec, ts_s: float = 1.0,
                 settings: SoftSensorSettings | None = None) -> None:
        if not isinstance(process, ModelSpec):
            raise TypeError(f'process: expected ModelSpec, got {type(process).__name__}')
        if set(process.output_names) != set(SIGNALS[:2]) or \
                set(process.input_names) != set(SIGNALS[2:]):
            raise ValueError(f'process model {process.name!r}: outputs {process.output_names} '
                             f'and inputs {process.input_names}; the soft sensor needs '
                             f'{SIGNALS[:2]} and {SIGNALS[2:]}')
        self.process = process
        self.settings = settings or SoftSensorSettings()
        self.model = discretise(process, ts_s, minimal='none')
        self.ts_s = self.model.ts
        self._in_order = [SIGNALS.index(name) for name in process.input_names]
        self._out_idx = [process.output_names.index(name) for name in SIGNALS[:2]]
        y0 = process.output_nominal()
        self._y0_tm, self._y0_pm = float(y0[self._out_idx[0]]), float(y0[self._out_idx[1]])
        self._A, self._B, self._C = self.model.A, self.model.B, self.model.C
        self.reset()

    def reset(self) -> None:
        """Forget the state: the model restarts at rest under the next good N and F."""
        self.x: np.ndarray | None = None
        self.start_time_s = math.nan
        self.last_inputs: np.ndarray | None = None     # last good [N, F] (physical)
        self._u_key: tuple[float, float] | None = None
        self._u_now = np.zeros(2)
        self.last_time_s = -math.inf

    @property
    def started(self) -> bool:
        """Whether the model runs (it has seen a good N and F)."""
        return self.x is not None

    def screen(self, time_s: float, values: Sequence[float | None],
               stamps: Sequence[float | None]) -> list[tuple[str, str]]:
        """``(input, why)`` for each bad input: missing, stale, NaN/inf, implausible."""
        s = self.settings
        lo, hi, timeout = s.plausible_min, s.plausible_max, s.stale_timeout_s
        bad = []
        for i in range(4):
            v, st = values[i], stamps[i]
            if v is None or st is None or st != st:
                bad.append((SIGNALS[i], 'missing'))
                continue
            age = time_s - st
            if age > timeout:
                bad.append((SIGNALS[i], f'stale ({age:.3g} s old > {timeout:g} s)'))
            elif not lo[i] <= v <= hi[i]:          # NaN fails every comparison
                v = float(v)
                if math.isnan(v):
                    why = 'NaN'
                elif math.isinf(v):
                    why = 'not finite'
                else:
                    why = f'implausible ({v:.6g} {_UNITS[i]} outside [{lo[i]:g}, {hi[i]:g}])'
                bad.append((SIGNALS[i], why))
        return bad

    def step(self, time_s: float, values: Sequence[float | None],
             stamps: Sequence[float | None] | None = None) -> ResidualStep:
        """One tick.

        Parameters
        ----------
        time_s : float
            Tick time, s (ROS time).
        values : sequence of 4 float or None
            T_m (tick mean, degC), P_m (tick mean, psi), N (rpm), F (kg/h); None = missing.
        stamps : sequence of 4 float or None, optional
            Arrival time of each value, s (None or NaN = missing); default all ``time_s``.
        """
        t = float(time_s)
        if len(values) != 4 or (stamps is not None and len(stamps) != 4):
            raise ValueError(f'values/stamps: expected 4 entries {list(SIGNALS)}')
        if t < self.last_time_s - _TIME_TOL:
            self.reset()                     # the clock jumped back: start again
        self.last_time_s = t
        bad = self.screen(t, values, (t, t, t, t) if stamps is None else stamps)
        bad_names = {name for name, _ in bad}
        if not bad_names & _INPUT_SET:
            nf = (float(values[2]), float(values[3]))
            if nf != self._u_key:
                self._u_key, self._u_now = nf, self._u(nf)
                self.last_inputs = np.array(nf)
            if self.x is None:
                self.x = self.model.steady_state(self._u_now)
                self.start_time_s = t
        model_tm = model_pm = r_tm = r_pm = math.nan
        x = self.x
        if x is not None:
            y = self._C @ x
            model_tm, model_pm = self._y0_tm + y[self._out_idx[0]], self._y0_pm + y[
                self._out_idx[1]]
            model_tm, model_pm = float(model_tm), float(model_pm)
            if not bad:
                r_tm = float(values[0]) - model_tm
                r_pm = float(values[1]) - model_pm
            self.x = self._A @ x + self._B @ self._u_now
        computed = not bad and x is not None
        warm = computed and t - self.start_time_s < self.settings.warmup_s
        if bad:
            status = 'hold: ' + '; '.join(f'{n}: {why}' for n, why in bad)
        elif warm:
            status = (f'warmup: process model started {t - self.start_time_s:.0f} s ago '
                      f'(< {self.settings.warmup_s:g} s)')
        else:
            status = 'ok'
        return ResidualStep(t, r_tm, r_pm, model_tm, model_pm, computed and not warm,
                            computed, tuple(bad), status)

    def _u(self, nf: tuple[float, float]) -> np.ndarray:
        """Model input deviations of physical (N, F) in the model's input order."""
        phys = np.array([nf[i - 2] for i in self._in_order])
        return self.process.inputs_to_model(phys)


@dataclass(frozen=True)
class ResidualSeries:
    """Residuals of a whole record (:func:`compute_residuals`): arrays over the ticks."""

    t: np.ndarray
    r_tm: np.ndarray
    r_pm: np.ndarray
    model_tm: np.ndarray
    model_pm: np.ndarray
    valid: np.ndarray
    ts_s: float


def compute_residuals(t_s: Any, tm: Any, pm: Any, n: Any, f: Any, process: ModelSpec,
                      ts_s: float = 1.0, settings: SoftSensorSettings | None = None
                      ) -> ResidualSeries:
    """Run :class:`ResidualTracker` over a record binned by :func:`bin_record`.

    The identification (:mod:`tse_ident.soft_sensor_fit`) calls this, so the fit sees the
    residuals the online sensor computes (holds and warm-up included).
    """
    rec = bin_record(t_s, tm, pm, n, f, ts_s)
    tracker = ResidualTracker(process, ts_s, settings)
    k = rec.t.size
    out = np.full((k, 4), np.nan)
    valid = np.zeros(k, dtype=bool)
    for i in range(k):
        st = [None if math.isnan(s) else float(s) for s in rec.stamps[i]]
        step = tracker.step(float(rec.t[i]), rec.values[i].tolist(), st)
        out[i] = (step.r_tm, step.r_pm, step.model_tm, step.model_pm)
        valid[i] = step.valid
    return ResidualSeries(rec.t, out[:, 0], out[:, 1], out[:, 2], out[:, 3], valid, ts_s)


def window_mask(t: np.ndarray, start_s: float, end_s: float, ts_s: float) -> np.ndarray:
    """Ticks of a lab sample window ``[start, end]``: ``start < t < end + ts``.

    Tick ``t`` averages ``(t - ts, t]``, so these are the ticks whose interval overlaps the
    window (for a window on the tick grid: exactly the ticks inside it). A window of zero
    length takes the one tick whose interval holds it.
    """
    t = np.asarray(t, dtype=float)
    tol = 1e-6 * ts_s
    if end_s - start_s <= tol:
        return (t >= start_s - tol) & (t < start_s + ts_s - tol)
    return (t > start_s + tol) & (t < end_s + ts_s - tol)


# -- the sensor ----------------------------------------------------------------------------
@dataclass(frozen=True)
class SoftSensorEstimate:
    """One tick of :class:`SoftSensor` (NaN where there is no estimate yet).

    Attributes
    ----------
    time_s : float
    melt_index : float
        Estimate, g/10 min.
    melt_index_std : float
        1-sigma, g/10 min (``melt_index * sigma_ln``).
    ln_melt_index, sigma_ln : float
        The same in ln units (bias included).
    viscosity, ln_viscosity, viscosity_sigma_ln : float
        Pa*s at 48 s^-1 and ln units; NaN without a viscosity regression.
    bias : float
        Lab bias, ln units.
    residuals : ResidualStep
    status : str
        ``ok``, ``warmup: ...``, ``suspect: ...`` or ``hold: ...``.
    holding : bool
    hold_s : float
        Time since the last fresh estimate, s (0 when not holding).
    """

    time_s: float
    melt_index: float
    melt_index_std: float
    ln_melt_index: float
    sigma_ln: float
    viscosity: float
    ln_viscosity: float
    viscosity_sigma_ln: float
    bias: float
    residuals: ResidualStep
    status: str
    holding: bool
    hold_s: float


@dataclass(frozen=True)
class LabUpdate:
    """Outcome of one lab result (:meth:`SoftSensor.apply_lab_result`).

    ``kind`` is ``applied`` or the rejection class (``no_melt_index``, ``malformed``,
    ``too_old``, ``future``, ``no_estimate``, ``duplicate``, ``outlier``); ``reason`` the
    text ('' when applied); ``error_ln`` the lab error ``e`` (NaN when not formed);
    ``estimate_ln`` the window mean of the estimate (bias-free); ``ticks`` the valid ticks
    in the window.
    """

    accepted: bool
    kind: str
    reason: str
    error_ln: float
    bias_before: float
    bias_after: float
    estimate_ln: float
    ticks: int
    result: LabResult | None


class SoftSensor:
    """Melt-index and viscosity soft sensor (see the module docstring).

    Parameters
    ----------
    model : SoftSensorModel
        The fitted regressions.
    process : ModelSpec
        The process model; its ``name`` must be ``model.process_model_name``.
    settings : SoftSensorSettings, optional
    ts_s : float, optional
        Tick, s (default ``model.ts``; must equal it: the coefficients belong to it).

    Raises
    ------
    ValueError
        Process model of another name, a tick unlike the file's, wrong model signals.
    """

    def __init__(self, model: SoftSensorModel, process: ModelSpec,
                 settings: SoftSensorSettings | None = None, ts_s: float | None = None
                 ) -> None:
        if not isinstance(model, SoftSensorModel):
            raise TypeError(f'model: expected SoftSensorModel, got {type(model).__name__}')
        if not isinstance(process, ModelSpec):
            raise TypeError(f'process: expected ModelSpec, got {type(process).__name__}')
        if process.name != model.process_model_name:
            raise ValueError(f'soft sensor {model.name!r} was fitted with process model '
                             f'{model.process_model_name!r}, given {process.name!r}')
        ts = model.ts if ts_s is None else float(ts_s)
        if abs(ts - model.ts) > 1e-9 * model.ts:
            raise ValueError(f'ts_s={ts:g} s: the soft sensor {model.name!r} was fitted at a '
                             f'tick of {model.ts:g} s')
        self.model = model
        self.settings = settings or SoftSensorSettings()
        self.tracker = ResidualTracker(process, ts, self.settings)
        self.ts_s = self.tracker.ts_s
        self.bias = 0.0
        self.lab_applied = 0
        self.lab_rejected = 0
        self.rejections: dict[str, int] = {}
        self.last_rejection = ''
        self.last_update: LabUpdate | None = None
        self.consecutive_outliers = 0
        self.last: SoftSensorEstimate | None = None
        self._applied_windows: deque[tuple[float, float]] = deque(maxlen=1000)
        self._restart()

    def _restart(self) -> None:
        n = int(math.ceil(self.settings.history_s / self.ts_s)) + 1
        self._history: deque[tuple[float, float, bool]] = deque(maxlen=n)
        self._filt: np.ndarray | None = None
        self._raw_ln = math.nan            # last fresh bias-free published ln MI
        self._raw_ln_visc = math.nan
        self._sigma = math.nan
        self._sigma_visc = math.nan
        self._fresh_time = math.nan
        self._last_time = -math.inf

    # -- settings -----------------------------------------------------------------------
    def update_settings(self, settings: SoftSensorSettings) -> None:
        """New tuning; a new ``history_s`` keeps the newest entries that fit."""
        if settings.history_s != self.settings.history_s:
            n = int(math.ceil(settings.history_s / self.ts_s)) + 1
            self._history = deque(self._history, maxlen=n)
        self.settings = settings
        self.tracker.settings = settings

    def reset_bias(self) -> float:
        """Bias back to 0 (and the outlier run cleared); returns the old bias."""
        old, self.bias, self.consecutive_outliers = self.bias, 0.0, 0
        return old

    # -- the tick -----------------------------------------------------------------------
    def step(self, time_s: float, values: Sequence[float | None],
             stamps: Sequence[float | None] | None = None) -> SoftSensorEstimate:
        """One tick: see :meth:`ResidualTracker.step` for ``values`` and ``stamps``."""
        t = float(time_s)
        if t < self._last_time - _TIME_TOL:
            self._restart()
        self._last_time = t
        res = self.tracker.step(t, values, stamps)
        mi, visc = self.model.melt_index, self.model.viscosity
        if res.computed:
            r = np.array([res.r_tm, res.r_pm])
            raw0 = mi.predict(*r)[0]             # unfiltered: history and fit agree
            self._history.append((t, raw0, res.valid))
            tau = self.settings.residual_filter_tau_s
            alpha = self.ts_s / (tau + self.ts_s)
            self._filt = r.copy() if self._filt is None else self._filt + alpha * (
                r - self._filt)
            self._raw_ln, self._sigma = mi.predict(*self._filt)
            if visc is not None:
                self._raw_ln_visc, self._sigma_visc = visc.predict(*self._filt)
            self._fresh_time = t
            holding, hold_s = False, 0.0
            sig, sig_v = self._sigma, self._sigma_visc
        else:
            self._history.append((t, math.nan, False))
            holding = True
            hold_s = t - self._fresh_time if math.isfinite(self._fresh_time) else math.nan
            grow = self.settings.hold_sigma_growth_per_min * (hold_s / 60.0)
            sig = math.hypot(self._sigma, grow)
            sig_v = math.hypot(self._sigma_visc, grow)
        ln_mi = self._raw_ln + self.bias
        ln_visc = self._raw_ln_visc + self.model.viscosity_per_ln_melt_index * self.bias
        status = res.status
        if status == 'ok' and self.consecutive_outliers >= _OUTLIERS_SUSPECT:
            status = (f'suspect: {self.consecutive_outliers} lab results in a row rejected as '
                      'outliers (model or bias wrong: ~/reset_bias or refit)')
        est = SoftSensorEstimate(
            time_s=t, melt_index=math.exp(ln_mi), melt_index_std=math.exp(ln_mi) * sig,
            ln_melt_index=ln_mi, sigma_ln=sig, viscosity=math.exp(ln_visc),
            ln_viscosity=ln_visc, viscosity_sigma_ln=sig_v, bias=self.bias, residuals=res,
            status=status, holding=holding, hold_s=hold_s)
        self.last = est
        return est

    # -- lab results --------------------------------------------------------------------
    def history(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t, bias-free ln MI estimate from unfiltered residuals, valid)`` arrays."""
        if not self._history:
            return np.empty(0), np.empty(0), np.empty(0, dtype=bool)
        t, v, ok = zip(*self._history)
        return np.array(t), np.array(v), np.array(ok, dtype=bool)

    def apply_lab_array(self, data: Sequence[float]) -> LabUpdate:
        """Decode a lab message's ``data`` (:meth:`LabResult.from_array`) and apply it; a
        malformed one is rejected (``kind='malformed'``)."""
        try:
            result = LabResult.from_array(data)
        except (TypeError, ValueError) as exc:
            return self._reject('malformed', f'malformed lab result: {exc}', None)
        return self.apply_lab_result(result)

    def apply_lab_result(self, result: LabResult) -> LabUpdate:
        """Update the bias from one lab result, aligned to its sample window."""
        if not isinstance(result, LabResult):
            raise TypeError(f'result: expected LabResult, got {type(result).__name__}')
        a, b = result.sample_start_s, result.sample_end_s
        where = f'sample [{a:.1f}, {b:.1f}] s'
        if math.isnan(result.melt_index_g_10min):
            return self._reject('no_melt_index', f'{where}: no melt index (NaN)', result)
        t, est, ok = self.history()
        ts = self.ts_s
        if t.size == 0 or a < t[0] - ts - _TIME_TOL:
            first = f'{t[0]:.1f} s' if t.size else 'nothing yet'
            return self._reject('too_old', f'{where}: older than the estimate history '
                                f'(starts at {first}; history_s '
                                f'{self.settings.history_s:g} s)', result)
        if b > t[-1] + _TIME_TOL:
            return self._reject('future', f'{where}: ends after the newest estimate '
                                f'({t[-1]:.1f} s): clock mismatch?', result)
        if (a, b) in self._applied_windows:
            return self._reject('duplicate', f'{where}: a result for this window was '
                                'applied already', result)
        mask = window_mask(t, a, b, ts)
        good = mask & ok
        if not good.any() or good.sum() < MIN_WINDOW_COVERAGE * mask.sum():
            return self._reject('no_estimate', f'{where}: {int(good.sum())} of '
                                f'{int(mask.sum())} ticks with a valid estimate (hold or '
                                'warm-up)', result)
        mean = float(np.mean(est[good]))
        e = math.log(result.melt_index_g_10min) - (mean + self.bias)
        limit = self.settings.outlier_limit_ln
        if abs(e) > limit:
            self.consecutive_outliers += 1
            return self._reject('outlier', f'{where}: lab error {e:+.3f} ln units exceeds '
                                f'the outlier limit {limit:g}', result, e, mean,
                                int(good.sum()))
        before = self.bias
        self.bias += self.settings.bias_gain * e
        self.consecutive_outliers = 0
        self.lab_applied += 1
        self._applied_windows.append((a, b))
        upd = LabUpdate(True, 'applied', '', e, before, self.bias, mean, int(good.sum()),
                        result)
        self.last_update = upd
        return upd

    def _reject(self, kind: str, reason: str, result: LabResult | None, e: float = math.nan,
                mean: float = math.nan, ticks: int = 0) -> LabUpdate:
        self.lab_rejected += 1
        self.rejections[kind] = self.rejections.get(kind, 0) + 1
        self.last_rejection = reason
        upd = LabUpdate(False, kind, reason, e, self.bias, self.bias, mean, ticks, result)
        self.last_update = upd
        return upd

    def counters(self) -> dict[str, Any]:
        """Diagnostic counters: applied, rejected (total and by kind), last rejection."""
        out: dict[str, Any] = {'lab_applied': self.lab_applied,
                               'lab_rejected': self.lab_rejected,
                               'consecutive_outliers': self.consecutive_outliers}
        for kind, count in sorted(self.rejections.items()):
            out[f'lab_rejected_{kind}'] = count
        if self.last_rejection:
            out['last_rejection'] = self.last_rejection
        return out


def load_process_model(model: SoftSensorModel, model_file: str | Path = '') -> ModelSpec:
    """The process model of ``model``: ``model_file`` or, when empty, the file it names.

    Raises
    ------
    FileNotFoundError
        No such model file.
    ValueError
        The model's ``name`` is not the one the soft sensor was fitted with (a
        :class:`~tse_mpc.model_file.ModelFileError` for a bad model file).
    """
    source = str(model_file) or model.process_model_file
    spec = load_model_file(source)
    if spec.name != model.process_model_name:
        raise ValueError(f'process model {source!r} is {spec.name!r}, but the soft sensor '
                         f'{model.name!r} was fitted with {model.process_model_name!r}')
    return spec
