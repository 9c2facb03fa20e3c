"""Local first-order ARMAX models of T_m vs N and their fuzzy global model (thesis ch. 7).

Each regime i has the local model of eq. 7.5 (t_s = 4 s, deviations from the regime centre)

.. math:: T'_m(k) = \\frac{\\gamma_i q^{-1}}{1 + \\beta_i q^{-1}} N'(k)
          + \\frac{1 + \\delta_i q^{-1}}{1 + \\beta_i q^{-1}} e(k),

with N' = N - N_i and T'_m = T_m - T_i (centres of Table 7.2). The global model (eq. 7.3)
blends the local outputs with the normalised membership weights h_i[z(k)] of
:mod:`tse_mpc.memberships`:

.. math:: y_m(k) = \\sum_i h_i[z(k)] (\\Delta y_i(k) + \\bar y_i).

The regimes are read from a ``tse-multimodel/1`` YAML file (``models/thesis_ch7_local.yaml``
holds Tables 7.1-7.4); :func:`local_tse_model` turns one regime into a 1x1 ``tse-model/1``
mapping for the MPC core.

Loading checks, each error naming the file and the regime: at most :data:`MAX_REGIMES` (16)
regimes (the n-MPC's global variant holds regimes x horizon^2 numbers), and every local model
stable and non-oscillating (-1 < beta < 0). Unlike ``tse-model/1`` there is no
``allow_unstable`` opt-in: the scheduler's static map, the global model's steady state and
the n-PI tuning all need each local model's steady-state gain gamma / (1 + beta), which an
unstable or integrating local model does not have; the key is refused with that reason.
"""
from __future__ import annotations

import importlib.resources
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tse_mpc.file_fields import load_checked_yaml
from tse_mpc.memberships import MembershipSettings, RegimeMemberships

__all__ = ['MultimodelError', 'LocalArmax', 'PiTuning', 'Regime', 'MultimodelSpec',
           'GlobalModel', 'load_multimodel', 'thesis_ch7_spec', 'local_tse_model',
           'THESIS_CH7_FILE']

SCHEMA = 'tse-multimodel/1'
THESIS_CH7_FILE = 'thesis_ch7_local.yaml'
MAX_REGIMES = 16


class MultimodelError(ValueError):
    """A multimodel file or a local model is malformed; the message names the field."""


def _finite(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise MultimodelError(f'{name} must be a number, got {value!r}') from exc
    if not math.isfinite(v):
        raise MultimodelError(f'{name} must be finite, got {value!r}')
    return v


@dataclass(frozen=True)
class LocalArmax:
    """First-order ARMAX model of eq. 7.5 around one operating point.

    Parameters
    ----------
    beta : float
        Denominator coefficient, A(q) = 1 + beta q^-1; -1 < beta < 0 (stable, non-oscillating).
    gamma : float
        Numerator coefficient, B(q) = gamma q^-1 (degC per rpm per sample).
    delta : float
        Noise numerator, C(q) = 1 + delta q^-1.
    ts_s : float
        Sample time of the model (s).
    centre_input : float
        Screw speed at the regime centre N_i (rpm).
    centre_output : float
        Melt temperature at the regime centre T_i (degC).
    state_b : float
        Input matrix B of the state-space form of Table 7.4 (the state scale); C = gamma / B.
    """

    beta: float
    gamma: float
    delta: float
    ts_s: float
    centre_input: float
    centre_output: float
    state_b: float = 0.125

    def __post_init__(self) -> None:
        for f in ('beta', 'gamma', 'delta', 'ts_s', 'centre_input', 'centre_output',
                  'state_b'):
            object.__setattr__(self, f, _finite(f, getattr(self, f)))
        if self.beta <= -1.0:
            raise MultimodelError(
                f'beta must be in (-1, 0): beta {self.beta} makes the local model unstable '
                f'(pole -beta = {-self.beta} >= 1); tse-multimodel/1 has no allow_unstable, '
                'the fuzzy global model needs a steady-state gain per regime')
        if not -1.0 < self.beta < 0.0:
            raise MultimodelError(
                f'beta must be in (-1, 0) (stable first-order pole -beta in (0, 1)), '
                f'got {self.beta}')
        if not -1.0 < self.delta < 1.0:
            raise MultimodelError(f'delta must be in (-1, 1) (invertible noise model), '
                                  f'got {self.delta}')
        if self.ts_s <= 0.0:
            raise MultimodelError(f'ts_s must be > 0, got {self.ts_s}')
        if self.state_b == 0.0:
            raise MultimodelError('state_b must be non-zero')

    @property
    def pole(self) -> float:
        """Discrete pole a = -beta (Table 7.4's A)."""
        return -self.beta

    @property
    def gain(self) -> float:
        """Steady-state gain K = gamma / (1 + beta) (degC/rpm; Table 7.2)."""
        return self.gamma / (1.0 + self.beta)

    @property
    def time_constant_s(self) -> float:
        """Time constant tau_p = -t_s / ln(-beta) (s; Table 7.2 rounds 48.2, 46.7, 55.9)."""
        return -self.ts_s / math.log(self.pole)

    def state_space(self) -> tuple[float, float, float]:
        """(A, B, C) of eq. 7.9 / Table 7.4: A = -beta, B = state_b, C = gamma / B."""
        return self.pole, self.state_b, self.gamma / self.state_b

    def resampled(self, dt_s: float) -> tuple[float, float]:
        """Pole and input coefficient (a, g) of the same model at sample time ``dt_s``.

        The first-order model is the ZOH image of K / (tau s + 1); its ZOH image at another
        sample time is exact in closed form (a^(dt/ts), K (1 - a^(dt/ts))), so no c2d/d2c
        round trip is needed.
        """
        dt = _finite('dt_s', dt_s)
        if dt <= 0.0:
            raise MultimodelError(f'dt_s must be > 0, got {dt_s}')
        a = self.pole ** (dt / self.ts_s)
        return a, self.gain * (1.0 - a)


@dataclass(frozen=True)
class PiTuning:
    """Local velocity-form PI tuning (Table 7.3).

    Parameters
    ----------
    kc : float
        Proportional gain K_c (rpm per degC), > 0 (T_m rises with N).
    tau_i_s : float
        Integral time tau_I (s), > 0.
    """

    kc: float
    tau_i_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, 'kc', _finite('kc', self.kc))
        object.__setattr__(self, 'tau_i_s', _finite('tau_i_s', self.tau_i_s))
        if self.kc <= 0.0:
            raise MultimodelError(f'kc must be > 0, got {self.kc}')
        if self.tau_i_s <= 0.0:
            raise MultimodelError(f'tau_i_s must be > 0, got {self.tau_i_s}')


@dataclass(frozen=True)
class Regime:
    """One operating regime: label, range, local model and local PI tuning."""

    name: str
    model: LocalArmax
    pi: PiTuning
    range: tuple[float, float] | None = None
    fit_percent: float | None = None


@dataclass(frozen=True)
class MultimodelSpec:
    """All regimes of a multimodel description, ordered by centre."""

    name: str
    regimes: tuple[Regime, ...]
    description: str = ''
    scheduling_variable: str = 'screw_speed'
    ts_s: float = 4.0

    def __post_init__(self) -> None:
        if not self.regimes:
            raise MultimodelError('regimes: at least one regime is needed')
        centres = [r.model.centre_input for r in self.regimes]
        if any(b <= a for a, b in zip(centres, centres[1:])):
            raise MultimodelError(f'regimes must be ordered by increasing centre, got {centres}')
        names = [r.name for r in self.regimes]
        if len(set(names)) != len(names):
            raise MultimodelError(f'regime names must be unique, got {names}')
        if any(abs(r.model.ts_s - self.ts_s) > 1e-12 for r in self.regimes):
            raise MultimodelError('every regime model must have the file ts')

    @property
    def names(self) -> tuple[str, ...]:
        """Regime labels."""
        return tuple(r.name for r in self.regimes)

    @property
    def centres(self) -> tuple[float, ...]:
        """Regime centres of the scheduling variable (rpm)."""
        return tuple(r.model.centre_input for r in self.regimes)

    @property
    def models(self) -> tuple[LocalArmax, ...]:
        """Local models in regime order."""
        return tuple(r.model for r in self.regimes)

    def membership_settings(self, shape: str = 'triangular', **kwargs: float
                            ) -> MembershipSettings:
        """Membership settings with this spec's centres and names."""
        return MembershipSettings(centres=self.centres, names=self.names, shape=shape,
                                  **kwargs)


def _get(mapping: Mapping[str, Any], key: str, where: str) -> Any:
    if not isinstance(mapping, Mapping) or key not in mapping:
        raise MultimodelError(f'{where}: missing key {key!r}')
    return mapping[key]


def parse_multimodel(doc: Mapping[str, Any]) -> MultimodelSpec:
    """Validate a ``tse-multimodel/1`` mapping and build the spec (errors name the key)."""
    if not isinstance(doc, Mapping):
        raise MultimodelError('multimodel document must be a mapping')
    if doc.get('schema') != SCHEMA:
        raise MultimodelError(f'schema must be {SCHEMA!r}, got {doc.get("schema")!r}')
    if 'allow_unstable' in doc:
        raise MultimodelError(
            'allow_unstable: not supported by tse-multimodel/1 (the scheduler, the global '
            'model and the n-PI tuning need every local model stable, -1 < beta < 0)')
    ts = _finite('ts', _get(doc, 'ts', 'file'))
    if ts <= 0.0:
        raise MultimodelError(f'ts must be > 0, got {ts}')
    b = _finite('state_space_b', doc.get('state_space_b', 0.125))
    raw = _get(doc, 'regimes', 'file')
    if not isinstance(raw, Sequence) or isinstance(raw, str):
        raise MultimodelError('regimes must be a list')
    if len(raw) > MAX_REGIMES:
        raise MultimodelError(f'regimes: {len(raw)} regimes, more than the maximum '
                              f'{MAX_REGIMES} (MAX_REGIMES)')
    scheduling = doc.get('scheduling') or {}
    if not isinstance(scheduling, Mapping):
        raise MultimodelError('scheduling must be a mapping, e.g. {variable: screw_speed}')
    regimes = []
    for i, r in enumerate(raw):
        where = f'regimes[{i}]'
        name = str(_get(r, 'name', where))
        centre = _get(r, 'centre', where)
        armax = _get(r, 'armax', where)
        pi = _get(r, 'pi', where)
        try:
            model = LocalArmax(
                beta=_get(armax, 'beta', where + '.armax'),
                gamma=_get(armax, 'gamma', where + '.armax'),
                delta=_get(armax, 'delta', where + '.armax'),
                ts_s=ts,
                centre_input=_get(centre, 'screw_speed', where + '.centre'),
                centre_output=_get(centre, 'melt_temperature', where + '.centre'),
                state_b=b)
            regimes.append(Regime(
                name=name, model=model,
                pi=PiTuning(kc=_get(pi, 'kc', where + '.pi'),
                            tau_i_s=_get(pi, 'tau_i_s', where + '.pi')),
                range=_range(r.get('range')),
                fit_percent=(None if r.get('fit_percent') is None
                             else _finite('fit_percent', r['fit_percent']))))
        except MultimodelError as exc:
            text = str(exc)
            raise MultimodelError(text if text.startswith(where) else f'{where}: {text}'
                                  ) from None
    return MultimodelSpec(name=str(doc.get('name', '')), regimes=tuple(regimes),
                          description=str(doc.get('description', '')),
                          scheduling_variable=str(scheduling.get('variable', 'screw_speed')),
                          ts_s=ts)


def _range(value: Any) -> tuple[float, float] | None:
    """A regime's ``range: [low, high]`` (rpm), or None."""
    if value is None:
        return None
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 2:
        raise MultimodelError(f'range must be [low, high], got {value!r}')
    return _finite('range[0]', value[0]), _finite('range[1]', value[1])


def load_multimodel(path: str | Path | None = None) -> MultimodelSpec:
    """Load a ``tse-multimodel/1`` YAML file (default: the shipped thesis ch. 7 file).

    Raises
    ------
    MultimodelError
        Missing file, invalid YAML or any check of :func:`parse_multimodel`; the message
        starts with the file path.
    """
    if path is None or str(path) in ('', 'thesis_ch7', THESIS_CH7_FILE):
        path = Path(str(importlib.resources.files('tse_mpc') / 'models' / THESIS_CH7_FILE))
    path = Path(path)
    if not path.is_file():
        raise MultimodelError(f'multimodel file not found: {path}')
    return load_checked_yaml(path, parse_multimodel, MultimodelError)


def thesis_ch7_spec() -> MultimodelSpec:
    """The shipped thesis ch. 7 regimes (Tables 7.1-7.4)."""
    return load_multimodel(None)


def local_tse_model(regime: Regime, *, with_noise: bool = True) -> dict[str, Any]:
    """One regime as a 1x1 ``tse-model/1`` mapping (N -> T_m, discrete, deviations at centre).

    The channel is ``num = [0, gamma]``, ``den = [1, beta]`` (coefficients of q^0, q^-1) at
    the model's t_s, with the ARMAX noise model C = [1, delta], D = A.
    """
    m = regime.model
    channel: dict[str, Any] = {
        'output': 'melt_temperature', 'input': 'screw_speed', 'form': 'discrete',
        'ts': m.ts_s, 'num': [0.0, m.gamma], 'den': [1.0, m.beta], 'delay_s': 0.0}
    if with_noise:
        channel['noise'] = {'C': [1.0, m.delta], 'D': [1.0, m.beta]}
    if regime.fit_percent is not None:
        channel['fit_percent'] = regime.fit_percent
    return {
        'schema': 'tse-model/1',
        'name': f'thesis_ch7_{regime.name}',
        'description': f'thesis ch. 7 local ARMAX model of {regime.name} (eq. 7.5)',
        'ts': m.ts_s,
        'inputs': [{'name': 'screw_speed', 'unit': 'rpm', 'nominal': m.centre_input,
                    'transform': {'kind': 'identity'}}],
        'outputs': [{'name': 'melt_temperature', 'unit': 'degC',
                     'nominal': m.centre_output}],
        'channels': [channel],
        'provenance': {'source': 'thesis Table 7.1 / 7.2', 'regime': regime.name},
    }


class GlobalModel:
    """Fuzzy global model of eq. 7.3, simulated from the input alone (infinite horizon).

    Every local model runs at every step on its own deviation input N - N_i; the output is
    the membership-weighted sum of the local absolute outputs.

    Parameters
    ----------
    spec : MultimodelSpec
        Regimes (local models).
    memberships : RegimeMemberships, optional
        Weights (default: triangular on the spec's centres). Names must match the spec.
    dt_s : float, optional
        Simulation step (s); default the models' t_s. Other steps use the exact ZOH
        re-sampling of :meth:`LocalArmax.resampled`.
    """

    def __init__(self, spec: MultimodelSpec, memberships: RegimeMemberships | None = None,
                 dt_s: float | None = None) -> None:
        self.spec = spec
        self.memberships = memberships or RegimeMemberships(spec.membership_settings())
        if tuple(self.memberships.names) != spec.names:
            raise MultimodelError(f'membership names {self.memberships.names} differ from '
                                  f'the regimes {spec.names}')
        if not np.allclose(self.memberships.centres, spec.centres):
            raise MultimodelError('membership centres differ from the regime centres')
        self.dt_s = spec.ts_s if dt_s is None else _finite('dt_s', dt_s)
        coeffs = [m.resampled(self.dt_s) for m in spec.models]
        self._a = np.array([c[0] for c in coeffs])
        self._g = np.array([c[1] for c in coeffs])
        self._u0 = np.array([m.centre_input for m in spec.models])
        self._y0 = np.array([m.centre_output for m in spec.models])
        self._k = np.array([m.gain for m in spec.models])
        self._x = np.zeros(len(spec.regimes))
        self._z = float(self._u0[len(self._u0) // 2])
        self._conv_cache: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
        self._block_cache: dict[tuple[int, ...], tuple[NDArray[np.float64], ...]] = {}
        self._inverse_grid: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None

    @property
    def local_deviations(self) -> NDArray[np.float64]:
        """Current local outputs Delta y_i (degC), shape (M,)."""
        return self._x.copy()

    def local_outputs(self) -> NDArray[np.float64]:
        """Current local absolute outputs Delta y_i + y_i (degC), shape (M,)."""
        return self._x + self._y0

    def reset(self, u: float, z: float | None = None) -> float:
        """Put every local model at its steady state for input ``u`` (rpm); return y_m."""
        u = _finite('u', u)
        self._x = self._k * (u - self._u0)
        self._z = u if z is None else _finite('z', z)
        return self.output()

    def output(self, z: float | None = None) -> float:
        """y_m(k) of eq. 7.3 with weights at ``z`` (default: the last scheduling value)."""
        if z is not None:
            self._z = _finite('z', z)
        h = self.memberships.weights(self._z)
        return float(h @ (self._x + self._y0))

    def step(self, u: float, z: float | None = None) -> float:
        """Apply ``u`` (rpm) over one step (ZOH) and return y_m at the end of it (degC).

        Parameters
        ----------
        u : float
            Screw speed held over the step (rpm).
        z : float, optional
            Scheduling value at the end of the step (default ``u``: scheduling on N).
        """
        u = _finite('u', u)
        self._x = self._a * self._x + self._g * (u - self._u0)
        return self.output(u if z is None else z)

    def predict(self, u_path: ArrayLike) -> NDArray[np.float64]:
        """y_m (degC) at the end of each step of ``u_path`` (rpm), from the current state.

        Eq. 7.3 along a path, scheduled on the input itself (h_i(u(k+j)) at the end of
        step j), without changing the model's state. Vectorised: each local state is a
        discrete convolution of its input, so one lower-triangular product per regime
        replaces the step-by-step loop of :meth:`step` (same numbers to rounding).

        Parameters
        ----------
        u_path : array_like, shape (P,)
            Input held over steps 1..P (rpm).

        Returns
        -------
        ndarray, shape (P,)
        """
        return self._path(u_path)[0]

    def predict_with_sensitivity(self, u_path: ArrayLike
                                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`predict` and its Jacobian dy(k+j)/du(k+l), shape (P, P), lower triangular.

        dy_j/du_l = sum_i h_i(u_j) a_i^(j-1-l) g_i for l < j (the local states), plus, on the
        diagonal, sum_i h_i'(u_j) (x_i(j) + y_i) (the weights move with u; h' by central
        differences of 1e-4 rpm, one-sided at the kinks of triangular memberships on
        average).
        """
        y, u, x, h = self._path(u_path)
        _, conv = self._convolution(u.size)
        jac = np.einsum('ji,ijk->jk', h, conv)
        eps = 1e-4
        dh = (self.memberships.weights(u + eps) - self.memberships.weights(u - eps)) / (2 * eps)
        jac[np.diag_indices(u.size)] += np.sum(dh * (x + self._y0), axis=1)
        return y, jac

    def predict_blocks(self, values: ArrayLike, blocks: Sequence[int]
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`predict_with_sensitivity` for a piecewise-constant path, on the blocks.

        The input is ``values[b]`` (rpm) held over ``blocks[b]`` samples (the planner's move
        blocks), P = sum(blocks). Returns y_m (degC) at the end of each of the P steps, shape
        (P,), and dy(k+j)/dvalues[b], shape (P, len(blocks)): the same numbers as the full-path
        methods times the block expansion, to rounding. Held inputs make it cheaper: each
        local convolution is summed over the blocks once (cached per ``blocks``) and the
        weights h_i and their slopes are needed at the block values only, so one evaluation
        costs O(M P n_blocks) instead of O(M P^2).
        """
        v = np.asarray(values, dtype=float).reshape(-1)
        key = tuple(int(b) for b in blocks)
        if v.size != len(key) or not np.all(np.isfinite(v)):
            raise MultimodelError(f'values: need {len(key)} finite block values, got {values!r}')
        powers, conv_blocks, conv_rows, index = self._blocks(key)
        # x_i(j) = a_i^j x_i(0) + sum_b C_i[j, b] v_b - u0_i sum_k conv_i[j, k]
        x = powers * self._x + (conv_blocks @ v).T - conv_rows.T * self._u0
        eps = 1e-4
        hw = self.memberships.weights(np.concatenate([v, v + eps, v - eps]))
        n_b = v.size
        h_b, dh_b = hw[:n_b], (hw[n_b:2 * n_b] - hw[2 * n_b:]) / (2 * eps)
        h, dh = h_b[index], dh_b[index]                                     # (P, M)
        y = np.sum(h * (x + self._y0), axis=1)
        jac = np.einsum('ji,ijb->jb', h, conv_blocks)
        jac[np.arange(index.size), index] += np.sum(dh * (x + self._y0), axis=1)
        return y, jac

    def _blocks(self, key: tuple[int, ...]) -> tuple[NDArray[np.float64], ...]:
        cached = self._block_cache.get(key)
        if cached is None:
            if not key or min(key) < 1:
                raise MultimodelError(f'blocks: need positive lengths, got {key}')
            n = sum(key)
            powers, conv = self._convolution(n)
            expand = np.repeat(np.eye(len(key)), key, axis=0)                # (P, n_b)
            index = np.repeat(np.arange(len(key)), key)
            cached = self._block_cache[key] = (powers, conv @ expand, conv.sum(axis=2), index)
        return cached

    def _path(self, u_path: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                 NDArray[np.float64], NDArray[np.float64]]:
        u = np.asarray(u_path, dtype=float).reshape(-1)
        if u.size == 0 or not np.all(np.isfinite(u)):
            raise MultimodelError('u_path: need a non-empty finite path')
        powers, conv = self._convolution(u.size)
        # x_i(j) = a_i^j x_i(0) + sum_{k<j} a_i^(j-1-k) g_i (u_k - u0_i), j = 1..P
        x = powers * self._x + np.einsum('ijk,ki->ji', conv, u[:, None] - self._u0)
        h = self.memberships.weights(u)
        return np.sum(h * (x + self._y0), axis=1), u, x, h

    def _convolution(self, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        cached = self._conv_cache.get(n)
        if cached is None:
            j = np.arange(1, n + 1)
            powers = self._a[None, :] ** j[:, None]                      # (P, M)
            lag = j[:, None] - 1 - np.arange(n)[None, :]                  # j-1-k
            conv = np.where(lag[None] >= 0,
                            self._a[:, None, None] ** np.maximum(lag, 0)[None]
                            * self._g[:, None, None], 0.0)               # (M, P, P)
            cached = self._conv_cache[n] = (powers, conv)
        return cached

    def inverse_steady_state(self, y: float, u_min: float, u_max: float) -> float:
        """Input (rpm) in [u_min, u_max] whose static output :meth:`steady_state` is ``y``.

        The steady-state target of the global-model MPC. The static map of Table 7.1/7.2 is
        increasing on 95-165 rpm (checked in the tests), so the inverse is unique; a ``y``
        beyond the map's range gives the nearer bound. Interpolated on one grid of 0.05 rpm
        steps, widened only when a range beyond it is asked for (the caller's range moves with
        the speed offset every sample; np.interp, a root finder per sample buys nothing at this
        resolution).
        """
        lo, hi = _finite('u_min', u_min), _finite('u_max', u_max)
        if not lo < hi:
            raise MultimodelError(f'need u_min < u_max, got {lo}, {hi}')
        grid = self._inverse_grid
        if grid is None or lo < grid[1][0] or hi > grid[1][-1]:
            step = 0.05
            if grid is not None:
                lo, hi = min(lo, grid[1][0]), max(hi, grid[1][-1])
            u = step * np.arange(math.floor(lo / step), math.ceil(hi / step) + 1)
            ys = np.maximum.accumulate(self.steady_state(u))    # guard: keep np.interp valid
            grid = self._inverse_grid = (ys, u)
        return float(np.clip(np.interp(_finite('y', y), grid[0], grid[1]), u_min, u_max))

    def steady_state(self, u: float | NDArray[np.float64]) -> NDArray[np.float64] | float:
        """Static map T_m(N) of the global model: sum_i h_i(N) (y_i + K_i (N - N_i))."""
        u_arr = np.asarray(u, dtype=float)
        h = self.memberships.weights(u_arr)
        y = np.sum(h * (self._y0 + self._k * (u_arr[..., None] - self._u0)), axis=-1)
        return float(y) if np.ndim(y) == 0 else y
