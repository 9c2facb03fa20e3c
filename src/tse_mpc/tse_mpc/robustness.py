"""Monte-Carlo robustness of the ch. 6 loop: plants drawn from an identified model's covariance.

An identified channel is uncertain: the toolbox estimates its parameters with a covariance
(:func:`tse_ident.pem.estimate`, saved by ``tse-ident fit --save`` as ``covariance`` over
``parameter_names``; a ``tse-model/1`` file keeps only the per-coefficient ``std``). This
module draws N plants from the multivariate normal of those parameters, rejects (and counts)
the draws that are not stable, runs each as the plant of the pure-Python ch. 6 loop
(:class:`tse_mpc.mpc_loop.MpcLoop`, the ``mpc`` node's filter and sampling, with the
controller on its nominal model) through a scenario, and reports the scenario report's
metrics and targets per draw and the fraction of draws meeting each target.

Pieces (no ROS, no ``tse_sim``; ``tse_mpc`` does not depend on the simulator):

- :class:`UncertainChannel` — one discrete SISO channel ``B(q)/A(q)`` with the mean and
  covariance of its free coefficients; :func:`channels_from_fit` reads a fit JSON (full
  covariance), :func:`channels_from_model_file` a model file's ``std`` (diagonal: the file
  does not carry the correlations, which for a slow ARMAX pole pair matter a lot, see
  :func:`load_uncertainty`).
- :func:`draw_plants` — N draws, each a :class:`PlantDraw` (stable or rejected, and why).
- :class:`LtiPlant` — the drawn channels (and the nominal ones not drawn) as a plant with the
  ``reset`` / ``step`` / ``held_commands`` of :class:`tse_sim.plant.ExtruderPlant`: inputs
  through the model's transforms, each channel a difference equation at its own sample
  time (continuous channels by ZOH at the plant step), dead times as input delays, white
  sensor noise on T_m and P_m (the ``thesis_ch6`` profile's 0.05 degC and 3 psi, or off).
- :func:`run_scenario_loop` — one closed loop through a :class:`LoopScenario`, metrics as
  :func:`tse_mpc.closed_loop_report.closed_loop_report` computes them from a bag, violations
  counted on what the plant received (:func:`tse_mpc.loop_metrics.actuator_checks`).
- :func:`run_robustness` — all of it, with a progress callback; :func:`summarise` the fractions.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
import json
import math
from pathlib import Path
import time
from typing import Any

import numpy as np

from tse_mpc.closed_loop_report import (BANDS, FINAL_WINDOW_S, LIMITS, NOMINAL, SMOOTH_S,
                                        targets_met)
from tse_mpc.loop_metrics import (MEASURED_TOL, actuator_checks, integral_errors,
                                  moving_average, overshoot_percent, piecewise_reference,
                                  resample, settling_time, steady_state_error)
from tse_mpc.model_file import ChannelSpec, ModelSpec, load_model_file
from tse_mpc.mpc_loop import MpcLoop

__all__ = ['UncertainChannel', 'channels_from_fit', 'channels_from_model_file',
           'load_uncertainty', 'PlantDraw', 'draw_plants', 'is_stable', 'PlantCommands',
           'PlantMeasurements', 'LtiPlant', 'LoopScenario', 'SCENARIOS', 'run_scenario_loop',
           'make_controller', 'run_robustness', 'summarise', 'THESIS_UNCERTAINTY']

#: The thesis's discrete models with their standard errors (eq. 4.13, 5.4, 5.7), a model file.
THESIS_UNCERTAINTY = 'thesis_ch6_tables_std'
#: White sensor noise (1 sigma) of the ``thesis_ch6`` profile: T_m degC, P_m psi.
PROFILE_NOISE_STD = (0.05, 3.0)
_OUTPUT_KEYS = ('melt_temperature', 'melt_pressure')
_INPUT_KEYS = ('screw_speed', 'feed_rate')


def _short(name: str) -> str:
    """``die/melt_temperature`` -> ``melt_temperature`` (model-file names are the last part;
    ``.../filtered`` and ``.../command`` name their signal)."""
    parts = [p for p in str(name).strip('/').split('/') if p]
    while len(parts) > 1 and parts[-1] in ('filtered', 'command', 'setpoint'):
        parts.pop()
    return parts[-1] if parts else str(name)


@dataclass(frozen=True)
class UncertainChannel:
    """One discrete channel ``y = B(q^-1) / A(q^-1) u`` with uncertain coefficients.

    Parameters
    ----------
    output, input : str
        Model-file names of the channel (``melt_temperature``, ``screw_speed``...).
    ts : float
        Channel sample time, s.
    num : sequence of float
        ``B`` in powers of q^-1 from q^0 (leading zeros = the samples of dead time).
    den : sequence of float
        ``A`` (times ``F``), monic, in powers of q^-1.
    free : sequence of (str, int)
        Where each drawn parameter goes: ``('num', i)`` or ``('den', i)`` (i >= 1 for den).
    names : sequence of str
        A name per parameter (``a1``, ``b1``, ...).
    covariance : ndarray, shape (p, p)
        Covariance of the free parameters (the mean is their value in ``num``/``den``).
    delay_s : float
        Dead time beyond the leading zeros of ``num``, s (a whole number of samples).
    source : str
        Where the covariance came from (printed in reports).
    input_transform : mapping, optional
        The input transform the fit used (``{'kind': 'power', 'exponent': 1.8}``), checked
        against the nominal model's by :func:`load_uncertainty`; None: not known.
    """

    output: str
    input: str
    ts: float
    num: tuple[float, ...]
    den: tuple[float, ...]
    free: tuple[tuple[str, int], ...]
    names: tuple[str, ...]
    covariance: np.ndarray
    delay_s: float = 0.0
    source: str = ''
    input_transform: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        num = tuple(float(v) for v in self.num)
        den = tuple(float(v) for v in self.den)
        if not den or den[0] != 1.0:
            raise ValueError(f'{self.label}: den must be monic, got {den}')
        cov = np.array(self.covariance, dtype=float)
        p = len(self.free)
        if cov.shape != (p, p) or len(self.names) != p:
            raise ValueError(f'{self.label}: covariance must be ({p}, {p}) with {p} names, got '
                             f'{cov.shape} and {len(self.names)}')
        if not np.all(np.isfinite(cov)):
            raise ValueError(f'{self.label}: covariance has non-finite entries')
        cov = 0.5 * (cov + cov.T)
        if p and np.linalg.eigvalsh(cov).min() < -1e-9 * max(1.0, np.abs(cov).max()):
            raise ValueError(f'{self.label}: covariance is not positive semi-definite')
        for part, i in self.free:
            if part not in ('num', 'den') or not (0 <= i < len(num if part == 'num' else den)) \
                    or (part == 'den' and i == 0):
                raise ValueError(f'{self.label}: bad free parameter {(part, i)}')
        if not (math.isfinite(self.ts) and self.ts > 0.0):
            raise ValueError(f'{self.label}: ts must be > 0, got {self.ts}')
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0.0):
            raise ValueError(f'{self.label}: delay_s must be >= 0, got {self.delay_s}')
        object.__setattr__(self, 'num', num)
        object.__setattr__(self, 'den', den)
        object.__setattr__(self, 'free', tuple((str(a), int(b)) for a, b in self.free))
        object.__setattr__(self, 'names', tuple(self.names))
        cov.setflags(write=False)
        object.__setattr__(self, 'covariance', cov)

    @property
    def label(self) -> str:
        """``'<output><-<input>'``."""
        return f'{self.output}<-{self.input}'

    @property
    def mean(self) -> np.ndarray:
        """The nominal value of each free parameter, shape (p,)."""
        return np.array([(self.num if part == 'num' else self.den)[i]
                         for part, i in self.free])

    def polynomials(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(num, den) with the free parameters set to ``theta`` (shape (p,))."""
        num, den = np.array(self.num), np.array(self.den)
        for (part, i), v in zip(self.free, np.asarray(theta, float)):
            (num if part == 'num' else den)[i] = v
        return num, den

    def gain(self, theta: np.ndarray | None = None) -> float:
        """Steady-state gain ``B(1)/A(1)`` (inf for a pole at 1)."""
        num, den = self.polynomials(self.mean if theta is None else theta)
        a1 = den.sum()
        return float(num.sum() / a1) if a1 != 0.0 else math.inf

    def channel_spec(self, theta: np.ndarray | None = None) -> ChannelSpec:
        """The (drawn) channel as a ``tse-model/1`` discrete channel."""
        num, den = self.polynomials(self.mean if theta is None else theta)
        return ChannelSpec(output=self.output, input=self.input, form='discrete',
                           num=tuple(num), den=tuple(den), delay_s=self.delay_s, ts=self.ts)


def channels_from_fit(data: Mapping[str, Any] | str | Path) -> list[UncertainChannel]:
    """The plant part ``B / (A F)`` of a ``tse-ident fit --save`` JSON with its covariance.

    Parameters
    ----------
    data : mapping or path
        :meth:`tse_ident.pem.PolyModel.to_dict` (keys ``A``, ``B``, ``F``, ``nk``, ``ts``,
        ``parameter_names``, ``covariance``, ``input``, ``output``).

    Returns
    -------
    list of UncertainChannel
        One channel; its parameters are the fit's ``a*``, ``b*`` and ``f*`` with the
        marginal covariance of the fit (the noise part ``c*``/``d*`` does not enter the plant).
        With both A and F estimated (``A F`` a product) the channel is refused.

    Raises
    ------
    ValueError
        No covariance, non-finite entries, or a structure with both A and F.
    """
    if not isinstance(data, Mapping):
        data = json.loads(Path(data).read_text(encoding='utf-8'))
    try:
        A, B, F = (np.asarray(data[k], float) for k in ('A', 'B', 'F'))
        names = list(data['parameter_names'])
        ts = float(data['ts'])
    except KeyError as exc:
        raise ValueError(f'fit JSON lacks {exc.args[0]!r} (expected tse-ident fit --save '
                         'output)') from None
    cov = data.get('covariance')
    if cov is None:
        raise ValueError('fit JSON has no covariance (tse-ident fit --save writes it)')
    cov = np.array([[np.nan if v is None else v for v in row] for row in cov], float)
    if A.size > 1 and F.size > 1:
        raise ValueError('fit with both A and F estimated: the plant denominator A F is a '
                         'product, not drawn here')
    den_poly, den_letter = (F, 'f') if F.size > 1 else (A, 'a')
    nk = int(data.get('nk', 0))
    free, idx, pnames = [], [], []
    for j, nm in enumerate(names):
        letter, order = nm[0], int(nm[1:])
        if letter == den_letter:
            free.append(('den', order))
        elif letter == 'b':
            free.append(('num', order))
        else:
            continue
        idx.append(j)
        pnames.append(nm)
    sub = cov[np.ix_(idx, idx)]
    meta = data.get('metadata') or {}
    transform = (meta.get('pipeline') or {}).get('transform')
    src = f"fit {data.get('structure', '?')} covariance" + (
        f" of {meta.get('source')}" if meta.get('source') else '')
    ch = UncertainChannel(output=_short(data.get('output', 'y')),
                          input=_short(data.get('input', 'u')), ts=ts, num=tuple(B),
                          den=tuple(den_poly), free=tuple(free), names=tuple(pnames),
                          covariance=sub, source=src, input_transform=transform)
    if nk and np.any(np.array(ch.num[:nk]) != 0.0):
        raise ValueError(f'{ch.label}: B has non-zero leading coefficients before nk={nk}')
    return [ch]


def channels_from_model_file(spec: ModelSpec | str | Path) -> list[UncertainChannel]:
    """The discrete channels of a model file that carry ``std``, with a diagonal covariance.

    A coefficient with standard error 0 is fixed. The file holds no correlations: the draws
    treat the coefficients as independent (see :func:`load_uncertainty`).
    """
    if not isinstance(spec, ModelSpec):
        spec = load_model_file(spec)
    out = []
    for ch in spec.channels:
        if ch.form != 'discrete' or not ch.std:
            continue
        num_std = ch.std.get('num', tuple(0.0 for _ in ch.num))
        den_std = ch.std.get('den', tuple(0.0 for _ in ch.den))
        if len(num_std) != len(ch.num) or len(den_std) != len(ch.den):
            raise ValueError(f'{ch.label}: std must have the lengths of num and den')
        d0 = ch.den[0]
        free, names, var = [], [], []
        for i, s in enumerate(num_std):
            if s > 0.0:
                free.append(('num', i))
                names.append(f'b{i}')
                var.append((s / d0) ** 2)
        for i, s in enumerate(den_std):
            if i > 0 and s > 0.0:
                free.append(('den', i))
                names.append(f'a{i}')
                var.append((s / d0) ** 2)
        out.append(UncertainChannel(
            output=ch.output, input=ch.input, ts=float(ch.ts),
            num=tuple(v / d0 for v in ch.num), den=tuple(v / d0 for v in ch.den),
            free=tuple(free), names=tuple(names), covariance=np.diag(var),
            delay_s=ch.delay_s, source=f'model file {spec.name} std (diagonal)'))
    return out


def load_uncertainty(paths: Sequence[str | Path] | None, nominal: ModelSpec
                     ) -> tuple[list[UncertainChannel], list[str]]:
    """Uncertain channels from fit JSONs and/or model files; notes for the report.

    Parameters
    ----------
    paths : sequence of path or model name, or None
        ``*.json``: a ``tse-ident fit --save`` file (full covariance); anything else: a
        ``tse-model/1`` file or shipped model name (its discrete channels' ``std``,
        diagonal). None or empty: :data:`THESIS_UNCERTAINTY`.
    nominal : ModelSpec
        The controller's model: every uncertain channel must name its inputs and outputs.

    Returns
    -------
    (channels, notes)
        A later file's channel replaces an earlier one of the same (output, input).

    Raises
    ------
    ValueError
        A channel naming a signal the nominal model lacks, a fit whose input transform
        differs from the model's, no uncertain channel at all.
    """
    notes: list[str] = []
    found: dict[tuple[str, str], UncertainChannel] = {}
    for p in (list(paths) if paths else [THESIS_UNCERTAINTY]):
        if str(p).endswith('.json'):
            chans = channels_from_fit(p)
        else:
            chans = channels_from_model_file(p)
            if chans:
                notes.append(f'{p}: standard errors without correlations (a model file keeps '
                             'only std): coefficients drawn independently')
        for ch in chans:
            if ch.output not in nominal.output_names or ch.input not in nominal.input_names:
                raise ValueError(f'{p}: channel {ch.label} names a signal the nominal model '
                                 f'{nominal.name} lacks (inputs {nominal.input_names}, '
                                 f'outputs {nominal.output_names})')
            tr = ch.input_transform
            if tr is not None:
                want = nominal.inputs[nominal.input_names.index(ch.input)].transform
                kind = tr.get('kind', 'identity')
                exp = float(tr.get('exponent', 1.0))
                if kind != want.kind or (kind == 'power' and abs(exp - want.exponent) > 1e-12):
                    raise ValueError(f'{p}: input transform {tr} differs from the nominal '
                                     f'model\'s {want} for {ch.input}')
            found[(ch.output, ch.input)] = ch
    if not found:
        raise ValueError(f'no uncertain channel in {list(paths or [])} (a model file needs '
                         'discrete channels with std, a fit JSON a covariance)')
    return list(found.values()), notes


def is_stable(den: np.ndarray, margin: float = 0.0) -> bool:
    """True when every root of ``den`` (in q^-1, i.e. the poles in z) lies in |z| < 1 - margin."""
    den = np.trim_zeros(np.asarray(den, float), 'b')
    if den.size <= 1:
        return True
    return bool(np.max(np.abs(np.roots(den))) < 1.0 - margin)


@dataclass(frozen=True)
class PlantDraw:
    """One draw: the parameters per channel and whether it was kept.

    ``rejected`` is '' for a stable draw, else the reason (the channel and its pole radius).
    """

    index: int
    theta: Mapping[str, np.ndarray]
    rejected: str = ''

    @property
    def kept(self) -> bool:
        return not self.rejected


def _sampler(cov: np.ndarray) -> np.ndarray:
    """A factor L with L L^T = cov (eigen-decomposition: a fixed or singular direction is
    allowed)."""
    w, v = np.linalg.eigh(cov)
    return v * np.sqrt(np.clip(w, 0.0, None))


def draw_plants(channels: Sequence[UncertainChannel], n: int, rng: np.random.Generator,
                scale: float = 1.0) -> list[PlantDraw]:
    """``n`` draws of every channel's parameters from N(mean, scale² cov); unstable ones marked.

    Parameters
    ----------
    channels : sequence of UncertainChannel
    n : int
        Number of draws (>= 1); every one is returned, rejected or not.
    rng : numpy.random.Generator
    scale : float
        Multiplies the standard errors (1 = the fit's).

    Returns
    -------
    list of PlantDraw
        A draw is rejected when any channel's denominator has a pole on or outside the unit
        circle (:func:`is_stable`).
    """
    if int(n) < 1:
        raise ValueError(f'n must be >= 1, got {n!r}')
    if not (math.isfinite(scale) and scale >= 0.0):
        raise ValueError(f'scale must be finite and >= 0, got {scale!r}')
    factors = [_sampler(ch.covariance) * scale for ch in channels]
    out = []
    for k in range(int(n)):
        theta, why = {}, ''
        for ch, L in zip(channels, factors):
            t = ch.mean + L @ rng.standard_normal(L.shape[1])
            theta[ch.label] = t
            _, den = ch.polynomials(t)
            if not why and not is_stable(den):
                r = float(np.max(np.abs(np.roots(den))))
                why = f'{ch.label}: pole radius {r:.4f} >= 1'
        out.append(PlantDraw(k, theta, why))
    return out


# ------------------------------------------------------------------------------------------
# the plant


@dataclass(frozen=True)
class PlantCommands:
    """Screw-speed command N (rpm) and feed-rate set-point F (kg/h)."""

    screw_speed_rpm: float
    feed_rate_kg_h: float


@dataclass(frozen=True)
class PlantMeasurements:
    """The sensors the 2x2 loop reads, at ``time_s`` (s)."""

    time_s: float
    die_melt_temperature_c: float
    die_melt_pressure_psi: float
    screw_speed_rpm: float
    feed_rate_kg_h: float


class _Siso:
    """A difference equation ``A y = B u`` run every ``every`` plant steps, input delayed by
    ``delay`` of its own samples; output held between its samples."""

    def __init__(self, out: int, inp: int, num: np.ndarray, den: np.ndarray, every: int,
                 delay: int) -> None:
        self.out, self.inp, self.every = out, inp, every
        self.b = [float(v) for v in num]
        self.a = [float(v) for v in den[1:]]
        self.delay = delay
        self.nu = len(self.b) + delay
        self.reset()

    def reset(self) -> None:
        self.u = [0.0] * self.nu          # u[0] = the newest input sample
        self.y = [0.0] * max(len(self.a), 1)
        self.value = 0.0
        self._pending = 0.0

    def sample(self, u: float) -> None:
        """Take the input at a channel sample (y of the next sample uses it through b1)."""
        self.u.insert(0, u)
        self.u.pop()
        d = self.delay
        b, us = self.b, self.u
        acc = b[0] * us[d] if b[0] else 0.0       # b0: direct feed of the held input
        for j in range(1, len(b)):
            acc += b[j] * us[j - 1 + d]
        for j, aj in enumerate(self.a):
            acc -= aj * self.y[j]
        if self.a:
            self.y.insert(0, acc)
            self.y.pop()
        self._pending = acc

    def publish(self) -> None:
        self.value = self._pending


def _zoh(num: Sequence[float], den: Sequence[float], dt: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretisation of ``num(s)/den(s)`` at ``dt``: (B, A) in q^-1, A monic."""
    from scipy.signal import cont2discrete

    numd, dend, _ = cont2discrete((np.asarray(num, float), np.asarray(den, float)), dt,
                                  method='zoh')
    numd = np.atleast_1d(np.squeeze(numd))
    dend = np.asarray(dend, float)
    numd = np.concatenate([np.zeros(dend.size - numd.size), numd])
    return numd / dend[0], dend / dend[0]


class LtiPlant:
    """The channels of a 2x2 model as a plant the ch. 6 loop can drive.

    Parameters
    ----------
    spec : ModelSpec
        Inputs (with their transforms and nominal values), outputs, and the channels the
        plant has; inputs must be ``screw_speed`` and ``feed_rate``, outputs
        ``melt_temperature`` and ``melt_pressure`` (the loop's).
    dt_s : float
        Plant step, s; every discrete channel's ``ts`` must be a whole multiple of it.
    noise_std : (float, float)
        White sensor noise on T_m (degC) and P_m (psi), 1 sigma; (0, 0) for none.
    rng : numpy.random.Generator, optional
        For the noise (default: seed 0).
    output_disturbance : callable, optional
        ``f(t_s) -> (dT_m degC, dP_m psi)`` added to the outputs (e.g. a recorded response).

    Notes
    -----
    A continuous channel ``num(s)/den(s) e^{-\\tau s}`` is run at ``dt_s`` by ZOH with the
    dead time as ``round(tau/dt)`` input samples; a discrete one at its own ``ts``: the
    input sampled every ``ts`` (held between) and the output updated ``ts`` later, the way
    the identified model describes the sampled plant. The actuators follow their commands at
    once (no drive lag or offset), so the measured N and F are the held commands; what the
    plant received each step is in :attr:`received`.
    """

    def __init__(self, spec: ModelSpec, dt_s: float = 0.1,
                 noise_std: tuple[float, float] = PROFILE_NOISE_STD,
                 rng: np.random.Generator | None = None,
                 output_disturbance: Callable[[float], tuple[float, float]] | None = None
                 ) -> None:
        if tuple(spec.input_names) != _INPUT_KEYS or tuple(spec.output_names) != _OUTPUT_KEYS:
            raise ValueError(f'spec: inputs must be {_INPUT_KEYS} and outputs {_OUTPUT_KEYS}, '
                             f'got {spec.input_names}, {spec.output_names}')
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f'dt_s must be > 0, got {dt_s!r}')
        self.spec = spec
        self.dt_s = float(dt_s)
        self.noise_std = (float(noise_std[0]), float(noise_std[1]))
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.output_disturbance = output_disturbance
        self._channels: list[_Siso] = []
        for ch in spec.channels:
            out = spec.output_names.index(ch.output)
            inp = spec.input_names.index(ch.input)
            if ch.form == 'continuous':
                num, den = _zoh(ch.num, ch.den, self.dt_s)
                every, delay = 1, int(round(ch.delay_s / self.dt_s))
            else:
                ratio = ch.ts / self.dt_s
                every = int(round(ratio))
                if abs(ratio - every) > 1e-9 or every < 1:
                    raise ValueError(f'{ch.label}: ts {ch.ts} s is not a multiple of dt_s '
                                     f'{self.dt_s} s')
                delay = int(round(ch.delay_s / ch.ts))
                if abs(ch.delay_s / ch.ts - delay) > 1e-9:
                    raise ValueError(f'{ch.label}: delay_s {ch.delay_s} is not a multiple of '
                                     f'its ts {ch.ts}')
                num = np.asarray(ch.num, float) / ch.den[0]
                den = np.asarray(ch.den, float) / ch.den[0]
            self._channels.append(_Siso(out, inp, num, den, every, delay))
        self._y0 = [float(v) for v in spec.output_nominal()]
        u0 = spec.input_nominal()
        self._rest = PlantCommands(float(u0[0]), float(u0[1]))
        self._noise = np.zeros((0, 2))
        self.reset()

    def reset(self) -> PlantMeasurements:
        """Back to the nominal rest point (steady state, zero deviations)."""
        for c in self._channels:
            c.reset()
        self.held_commands = self._rest
        self._u_for: PlantCommands | None = None
        self._u = [0.0, 0.0]
        self.time_s = 0.0
        self._k = 0
        self._noise_at = 0
        self.received: list[tuple[float, float, float]] = []
        return self._measure()

    def _draw_noise(self) -> None:
        self._noise = self.rng.standard_normal((4096, 2)) * np.array(self.noise_std)
        self._noise_at = 0

    def _measure(self) -> PlantMeasurements:
        y = list(self._y0)
        for c in self._channels:
            y[c.out] += c.value
        if self.output_disturbance is not None:
            d = self.output_disturbance(self.time_s)
            y[0] += d[0]
            y[1] += d[1]
        if self.noise_std[0] or self.noise_std[1]:
            if self._noise_at >= len(self._noise):
                self._draw_noise()
            e = self._noise[self._noise_at]
            self._noise_at += 1
            y[0] += float(e[0])
            y[1] += float(e[1])
        h = self.held_commands
        return PlantMeasurements(self.time_s, y[0], y[1], h.screw_speed_rpm, h.feed_rate_kg_h)

    def step(self, cmd: PlantCommands | None = None) -> PlantMeasurements:
        """One step under ``cmd`` (None keeps the held one); the measurements after it.

        A non-finite command is ignored (the held one stays), as the simulator does.
        """
        if cmd is not None and math.isfinite(cmd.screw_speed_rpm) \
                and math.isfinite(cmd.feed_rate_kg_h):
            self.held_commands = cmd
        h = self.held_commands
        self.received.append((self.time_s, h.screw_speed_rpm, h.feed_rate_kg_h))
        if h is not self._u_for:       # the transform only when the commands changed
            self._u = [float(v) for v in self.spec.inputs_to_model(
                np.array([h.screw_speed_rpm, h.feed_rate_kg_h]))]
            self._u_for = h
        u = self._u
        k = self._k
        for c in self._channels:
            if k % c.every == 0:
                c.sample(u[c.inp])
            if (k + 1) % c.every == 0:
                c.publish()
        self._k = k + 1
        self.time_s = self._k * self.dt_s
        return self._measure()


def plant_spec(nominal: ModelSpec, channels: Sequence[UncertainChannel],
               theta: Mapping[str, np.ndarray] | None = None) -> ModelSpec:
    """The nominal model with each uncertain channel replaced by its draw (or mean).

    A channel of ``channels`` the nominal model lacks (e.g. N -> P_m) is added.
    """
    drawn = {(ch.output, ch.input): ch.channel_spec(None if theta is None
                                                    else theta[ch.label]) for ch in channels}
    out = [drawn.pop((c.output, c.input), c) for c in nominal.channels]
    out += list(drawn.values())
    return ModelSpec(name=f'{nominal.name}_draw', ts=nominal.ts, inputs=nominal.inputs,
                     outputs=nominal.outputs, channels=tuple(out),
                     description='robustness draw', allow_unstable=True)


# ------------------------------------------------------------------------------------------
# the scenario


@dataclass(frozen=True)
class LoopScenario:
    """A ch. 6 scenario for the pure-Python loop.

    Parameters
    ----------
    name : str
        The scenario's name (its targets are :data:`tse_mpc.closed_loop_report.TARGETS`).
    duration_s : float
        Sim seconds.
    enable_at_s : float
        The one ``~/enable true`` (AUTO, bumpless from the held commands).
    setpoint_changes : tuple of (t_s, T_m degC, P_m psi)
        Set-point changes, applied on the first controller sample at or after ``t_s``.
    disturbance_at_s : float or None
        Time of the scenario's event (the polypropylene addition), for the recovery metrics;
        the plant's ``output_disturbance`` carries its effect.
    """

    name: str
    duration_s: float
    enable_at_s: float = 5.0
    setpoint_changes: tuple[tuple[float, float, float], ...] = ()
    disturbance_at_s: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > self.enable_at_s >= 0.0):
            raise ValueError(f'duration_s ({self.duration_s}) must exceed enable_at_s '
                             f'({self.enable_at_s}) >= 0')


#: The shipped ch. 6 scenarios (``src/tse_mpc/tse_mpc/scenarios/*.yaml``) as loop scenarios.
SCENARIOS = {
    'tm_step': LoopScenario('tm_step', 900.0, 5.0, ((120.0, 212.0, 350.0),)),
    'pm_step': LoopScenario('pm_step', 900.0, 5.0, ((120.0, 211.0, 370.0),)),
    'regulation': LoopScenario('regulation', 1200.0, 5.0),
    'pp_disturbance': LoopScenario('pp_disturbance', 1200.0, 5.0, (), 305.0),
}


def make_controller(kind: str, spec: ModelSpec):
    """The ``mpc`` node's controller on ``spec`` (thesis settings) or the ``pi`` baseline."""
    if kind == 'mpc':
        from tse_mpc.mpc_core import MpcController
        return MpcController(spec)
    if kind == 'pi':
        from tse_mpc.pi_control import PiController
        return PiController(spec)
    raise ValueError(f"controller must be 'mpc' or 'pi', got {kind!r}")


def _cv_metrics(grid, y1, r, changes, cv, t_enable, t_dist) -> dict[str, float]:
    """One CV's metrics as :func:`tse_mpc.closed_loop_report.closed_loop_report` has them."""
    ys = moving_average(y1, int(SMOOTH_S))
    iae, ise = integral_errors(grid, r, y1)
    m = {'iae': iae, 'ise': ise,
         'steady_state_error': steady_state_error(grid, r, y1, FINAL_WINDOW_S)}
    pre = (grid >= t_enable) & (grid < (changes[0][0] if changes else (t_dist or grid[-1])))
    m['noise_2sigma_raw'] = float(2 * np.nanstd(y1[pre] - ys[pre])) if pre.sum() > 20 \
        else float('nan')
    if changes:
        t_step, new = changes[-1]
        old = changes[-2][1] if len(changes) > 1 else NOMINAL[cv]
        m['settling_time_s'] = settling_time(grid, ys, new, BANDS[cv], t_step)
        m['overshoot_percent'] = overshoot_percent(grid, ys, old, new, t_step)
    elif t_dist is not None:
        m['recovery_time_s'] = settling_time(grid, ys, NOMINAL[cv], BANDS[cv], t_dist)
        m['max_deviation_smoothed'] = float(np.nanmax(np.abs(ys[grid >= t_dist] - NOMINAL[cv])))
    else:
        m['max_deviation_smoothed'] = float(np.nanmax(np.abs(ys - r)))
    m['max_deviation_smoothed_from_setpoint'] = float(np.nanmax(np.abs(ys - r)))
    return m


def run_scenario_loop(plant: LtiPlant | Any, controller: Any, scenario: LoopScenario,
                      ts_s: float = 1.0, pm_alpha: float = 0.03) -> dict[str, Any]:
    """One closed loop of the ``mpc`` node's logic against ``plant`` through ``scenario``.

    The plant is reset and stepped every ``plant.dt_s``; :class:`MpcLoop` filters P_m,
    samples the controller every ``ts_s`` and holds the commands; AUTO at
    ``scenario.enable_at_s`` from the held commands (the node's default).

    Returns
    -------
    dict
        ``cv`` (per CV: iae, ise, steady_state_error, noise_2sigma_raw, settling or recovery
        time, overshoot, largest smoothed deviation), ``inputs`` (per input:
        :func:`~tse_mpc.loop_metrics.actuator_checks` on the command stream the controller
        sent, the commands the plant held each step and the measured values, quantum 0),
        ``violations_total``, ``targets_met`` and ``sim_s``/``wall_s``.
    """
    t0 = time.perf_counter()
    dt = plant.dt_s
    m = plant.reset()
    held = plant.held_commands
    loop = MpcLoop(controller, [held.screw_speed_rpm, held.feed_rate_kg_h], ts_s=ts_s,
                   dt_s=dt, pm_alpha=pm_alpha, enable_at_s=scenario.enable_at_s,
                   start_from_commands=True)
    sp = [NOMINAL['T_m'], NOMINAL['P_m']]
    loop.set_setpoint(*sp)
    pending = sorted(scenario.setpoint_changes)
    changes: dict[str, list[tuple[float, float]]] = {'T_m': [], 'P_m': []}
    n = int(round(scenario.duration_s / dt))
    ts_y = np.empty(n)
    ys = np.empty((n, 2))
    meas_u = np.empty((n, 2))
    cmd_t: list[float] = []
    cmd_u: list[tuple[float, float]] = []
    cmd = held
    every = int(round(ts_s / dt))
    for k in range(n):
        t = m.time_s
        if k % every == 0 and pending and t >= pending[0][0] - 1e-9:
            tc, tm_sp, pm_sp = pending.pop(0)
            for cv, old, new in (('T_m', sp[0], tm_sp), ('P_m', sp[1], pm_sp)):
                if new != old:
                    changes[cv].append((t, new))
            sp = [tm_sp, pm_sp]
            loop.set_setpoint(*sp)
        move = loop.sample(t, m.die_melt_temperature_c, m.die_melt_pressure_psi,
                           m.screw_speed_rpm, m.feed_rate_kg_h)
        ts_y[k] = t
        ys[k] = (m.die_melt_temperature_c, m.die_melt_pressure_psi)
        meas_u[k] = (m.screw_speed_rpm, m.feed_rate_kg_h)
        if move is not None and move.send and loop.auto:
            c = loop.commands
            cmd_t.append(t)
            cmd_u.append((float(c[0]), float(c[1])))
            cmd = PlantCommands(float(c[0]), float(c[1]))
        m = plant.step(cmd)
    wall_loop = time.perf_counter() - t0
    t_enable = scenario.enable_at_s
    t_dist = scenario.disturbance_at_s
    t_end = ts_y[-1]
    grid = np.arange(np.ceil(t_enable), np.floor(t_end) + 1.0, 1.0)
    metrics: dict[str, Any] = {'evaluated_from_s': float(t_enable),
                               'evaluated_to_s': float(t_end), 'cv': {}, 'inputs': {}}
    for j, cv in enumerate(('T_m', 'P_m')):
        y1 = resample(ts_y, ys[:, j], grid)
        r = piecewise_reference(grid, NOMINAL[cv], changes[cv])
        metrics['cv'][cv] = _cv_metrics(grid, y1, r, changes[cv], cv, t_enable, t_dist)
    rec = np.array(plant.received) if getattr(plant, 'received', None) else None
    ct = np.array(cmd_t)
    cu = np.array(cmd_u).reshape(-1, 2)
    for j, name in enumerate(('N', 'F')):
        held_s = (rec[:, 0], rec[:, 1 + j]) if rec is not None else None
        metrics['inputs'][name] = actuator_checks(
            (ct, cu[:, j]), LIMITS[name], setpoint=held_s, measured=(ts_y, meas_u[:, j]),
            measured_tol=MEASURED_TOL[name], quantum_s=0.0, t_from_s=t_enable,
            command_from_s=t_enable - 1.0)
    metrics['violations_total'] = int(sum(v['bound_violations'] + v['rate_violations']
                                          for v in metrics['inputs'].values()))
    metrics['targets_met'] = targets_met(scenario.name, metrics['cv'],
                                         metrics['violations_total'])
    metrics['sim_s'] = float(n * dt)
    metrics['wall_s'] = time.perf_counter() - t0
    metrics['loop_wall_s'] = wall_loop
    return metrics


@dataclass
class RobustnessResult:
    """Every draw's outcome and the summary (:func:`summarise`)."""

    scenario: str
    controller: str
    draws: list[dict[str, Any]] = field(default_factory=list)
    channels: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {'scenario': self.scenario, 'controller': self.controller,
                'channels': self.channels, 'notes': self.notes, 'summary': self.summary,
                'draws': self.draws}


def summarise(draws: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Counts and the fraction of the run draws meeting each target and all of them.

    Fractions are over the draws that ran (stable); rejected draws are counted apart and a
    draw whose run raised counts as meeting no target.
    """
    rejected = [d for d in draws if d.get('rejected')]
    failed = [d for d in draws if not d.get('rejected') and d.get('error')]
    ran = [d for d in draws if not d.get('rejected')]
    names: list[str] = []
    for d in ran:
        for k in (d.get('targets_met') or {}):
            if k not in names:
                names.append(k)
    frac = {}
    for k in names:
        met = sum(1 for d in ran if (d.get('targets_met') or {}).get(k) is True)
        frac[k] = {'met': met, 'of': len(ran), 'fraction': met / len(ran) if ran else None}
    all_met = sum(1 for d in ran if d.get('targets_met') and all(d['targets_met'].values()))
    return {'draws': len(draws), 'rejected_unstable': len(rejected), 'ran': len(ran),
            'failed': len(failed), 'targets': frac,
            'all_targets': {'met': all_met, 'of': len(ran),
                            'fraction': all_met / len(ran) if ran else None}}


def run_robustness(nominal: ModelSpec, channels: Sequence[UncertainChannel],
                   scenario: LoopScenario, n: int, *, seed: int = 0, controller: str = 'mpc',
                   scale: float = 1.0, noise_std: tuple[float, float] = PROFILE_NOISE_STD,
                   dt_s: float = 0.1,
                   output_disturbance: Callable[[float], tuple[float, float]] | None = None,
                   progress: Callable[[dict[str, Any]], None] | None = None,
                   notes: Sequence[str] = (),
                   controller_factory: Callable[[], Any] | None = None) -> RobustnessResult:
    """Draw ``n`` plants, run every stable one through ``scenario``, summarise.

    The controller (``controller`` on ``nominal``, or what ``controller_factory`` builds, e.g.
    a graph's ``mpc_tuned`` node configuration; ``controller`` is then its label) is built
    anew for each draw; draw ``k``'s sensor noise uses ``default_rng([seed, k])``, the draws
    themselves ``default_rng(seed)``. ``progress`` gets each draw's record as it finishes.
    """
    rng = np.random.default_rng(seed)
    draws = draw_plants(channels, n, rng, scale)
    res = RobustnessResult(scenario.name, controller, notes=list(notes))
    res.channels = [{'channel': ch.label, 'ts': ch.ts, 'source': ch.source,
                     'parameters': list(ch.names), 'mean': ch.mean.tolist(),
                     'std': np.sqrt(np.diag(ch.covariance)).tolist(),
                     'gain': ch.gain()} for ch in channels]
    for d in draws:
        rec: dict[str, Any] = {'draw': d.index,
                               'parameters': {k: v.tolist() for k, v in d.theta.items()},
                               'gain': {ch.label: ch.gain(d.theta[ch.label])
                                        for ch in channels},
                               'rejected': d.rejected}
        if d.kept:
            try:
                plant = LtiPlant(plant_spec(nominal, channels, d.theta), dt_s=dt_s,
                                 noise_std=noise_std, rng=np.random.default_rng([seed, d.index]),
                                 output_disturbance=output_disturbance)
                ctrl = (controller_factory() if controller_factory is not None
                        else make_controller(controller, nominal))
                ts = getattr(getattr(ctrl, 'settings', None), 'ts', None) or nominal.ts
                m = run_scenario_loop(plant, ctrl, scenario, ts_s=ts)
                rec.update(m)
            except Exception as exc:  # noqa: BLE001 - a draw that fails is reported, not dropped
                rec['error'] = f'{type(exc).__name__}: {exc}'
                rec['targets_met'] = None
        res.draws.append(rec)
        if progress is not None:
            progress(rec)
    res.summary = summarise(res.draws)
    return res
