"""Model files of schema ``tse-model/1``: dataclasses, validation, YAML load and save.

The model file is the contract between identification (which writes it) and the MPC (which
reads it). This module is the only place that knows the YAML layout; everybody else works
with the frozen dataclasses below. The layout (see ``/tmp/team/common.md``)::

    schema: tse-model/1
    name: thesis_ch6
    description: free text
    ts: 1.0                        # s, controller sample time
    inputs:                        # order = MPC input order
      - {name: screw_speed, unit: rpm, nominal: 140.0,
         transform: {kind: power, exponent: 1.8}}
      - {name: feed_rate, unit: kg/h, nominal: 6.0, transform: {kind: identity}}
    outputs:                       # order = MPC output order
      - {name: melt_temperature, unit: degC, nominal: 211.0}
    channels:                      # (output, input) pairs not listed are zero
      - {output: melt_temperature, input: screw_speed, form: continuous,
         num: [...], den: [...], delay_s: 0.0}
      - {output: melt_pressure, input: feed_rate, form: discrete, ts: 1.0,
         num: [0.0, 0.0879, 0.488], den: [1.0, -1.796, 0.809], delay_s: 24.0,
         noise: {C: [...], D: [...]}, std: {num: [...], den: [...]}, fit_percent: 93.0}
    provenance: {}                 # optional free mapping
    allow_unstable: false          # optional: true accepts poles that are not stable

Conventions
-----------
* ``form: continuous``: ``num``/``den`` in descending powers of ``s``; the channel is
  ``num(s)/den(s) * exp(-delay_s * s)``.
* ``form: discrete``: ``num``/``den`` hold the coefficients of ``q^0, q^-1, ...`` (MATLAB's B
  and F; B carries its ``nk`` leading zeros) at the channel's own sample time ``ts``;
  ``delay_s`` is extra dead time beyond the leading zeros of ``num``.
* The model input is the transformed deviation ``u_j = f_j(phys_j) - f_j(nominal_j)`` with
  ``f`` the input's :class:`Transform`; outputs are deviations from their nominal values.

Limits checked at load (:func:`model_from_dict`, :func:`load_model_file`) and again by the
realisation at the controller's own sample time (:func:`check_model_size`), so that a wrong
file fails in milliseconds with the file, the channel and the limit instead of allocating
(a 1e6 s dead time is a 1e6-state register) or computing for minutes:

* :data:`MAX_DELAY_SAMPLES` (300): dead time of one channel in samples of the sample time
  (the thesis's longest is 56 s at 1 s); a fractional dead time counts as the next sample;
* :data:`MAX_ORDER` (10): order of one channel (its number of poles; the thesis's are 2 and 3);
* :data:`MAX_STATES` (400): states of the whole realisation, the channel orders plus one shift
  register per input as long as its longest dead time (62 for the thesis model). The MPC's
  set-up grows with the cube of the states: about 0.05 s at 62, 1 s at 300, 8 s at 600.

A channel with a pole that is not asymptotically stable (continuous ``Re(s) >= 0``, discrete
``|z| >= 1``, integrators included) is refused unless the file says ``allow_unstable: true``:
an identified model with such a pole is usually a bad fit, and the MPC's offset-free
estimator is designed for a stable plant.

Stable API (imported by ``tse_ident`` to write identified models): :class:`Transform`,
:class:`InputSpec`, :class:`OutputSpec`, :class:`ChannelSpec`, :class:`ModelSpec`,
:func:`load_model_file`, :func:`save_model_file`, :func:`model_from_dict`,
:func:`model_to_dict`, :class:`ModelFileError`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from tse_mpc.file_fields import FieldChecks, load_checked_yaml

__all__ = [
    'SCHEMA', 'ModelFileError', 'Transform', 'InputSpec', 'OutputSpec', 'ChannelSpec',
    'ModelSpec', 'load_model_file', 'save_model_file', 'model_from_dict', 'model_to_dict',
    'models_dir', 'resolve_model_path', 'check_model_size', 'check_model_stability',
    'unstable_poles', 'MAX_DELAY_SAMPLES', 'MAX_ORDER', 'MAX_STATES',
]

SCHEMA = 'tse-model/1'
MAX_DELAY_SAMPLES = 300
MAX_ORDER = 10
MAX_STATES = 400
_STABILITY_MARGIN = 1e-9    # a pole this close to the stability boundary counts as on it
_TRANSFORM_KINDS = ('identity', 'power')
_FORMS = ('continuous', 'discrete')


class ModelFileError(ValueError):
    """A model file or model dictionary violates schema ``tse-model/1``.

    The message always starts with the key path of the offending entry, e.g.
    ``channels[1].den``.
    """


_CHECKS = FieldChecks(ModelFileError)
_err = _CHECKS.err
_finite = _CHECKS.number


def _coeffs(key: str, value: Any) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise _err(key, f'expected a list of numbers, got {value!r}')
    out = tuple(_finite(f'{key}[{i}]', v) for i, v in enumerate(value))
    if not out:
        raise _err(key, 'must not be empty')
    return out


_name = _CHECKS.text


@dataclass(frozen=True)
class Transform:
    """Static input linearising transform ``f`` (thesis eq. 4.1-4.7).

    Parameters
    ----------
    kind : {'identity', 'power'}
        ``identity``: ``f(x) = x``; ``power``: ``f(x) = x ** exponent`` (x > 0), e.g. the
        thesis's ``u1 = N^1.8`` (T_m) and ``u2 = N^-0.2`` (P_m), power-law index n = 0.8.
    exponent : float
        Exponent of the ``power`` kind (non-zero); must be 1.0 for ``identity``.
    """

    kind: str = 'identity'
    exponent: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in _TRANSFORM_KINDS:
            raise _err('transform.kind', f'must be one of {_TRANSFORM_KINDS}, got {self.kind!r}')
        exponent = _finite('transform.exponent', self.exponent)
        if self.kind == 'power' and exponent == 0.0:
            raise _err('transform.exponent', 'must be non-zero for kind power')
        if self.kind == 'identity' and exponent != 1.0:
            raise _err('transform.exponent', 'only kind power takes an exponent')
        object.__setattr__(self, 'exponent', exponent)

    @property
    def increasing(self) -> bool:
        """True when ``f`` is increasing on its domain (False for negative exponents)."""
        return self.kind == 'identity' or self.exponent > 0.0

    def _check_domain(self, phys: np.ndarray) -> None:
        if self.kind == 'power' and np.any(phys[np.isfinite(phys)] <= 0.0):
            raise ValueError(f'phys: power transform needs values > 0, got {phys!r}')

    def apply(self, phys: float | np.ndarray) -> float | np.ndarray:
        """Return ``f(phys)`` (engineering units -> model units); NaN passes through.

        Raises
        ------
        ValueError
            A finite value outside the domain (``<= 0`` for kind ``power``).
        """
        x = np.asarray(phys, dtype=float)
        self._check_domain(x)
        out = x if self.kind == 'identity' else np.power(x, self.exponent)
        return float(out) if out.ndim == 0 else out

    def inverse(self, u: float | np.ndarray) -> float | np.ndarray:
        """Return ``f^-1(u)`` (model units -> engineering units); NaN passes through."""
        x = np.asarray(u, dtype=float)
        self._check_domain(x)
        out = x if self.kind == 'identity' else np.power(x, 1.0 / self.exponent)
        return float(out) if out.ndim == 0 else out

    def derivative(self, phys: float | np.ndarray) -> float | np.ndarray:
        """Return ``df/dphys`` at ``phys`` (model units per engineering unit)."""
        x = np.asarray(phys, dtype=float)
        self._check_domain(x)
        if self.kind == 'identity':
            out = np.ones_like(x)
        else:
            out = self.exponent * np.power(x, self.exponent - 1.0)
        return float(out) if out.ndim == 0 else out


@dataclass(frozen=True)
class InputSpec:
    """One manipulated input: ``name``, engineering ``unit``, ``nominal`` value, transform."""

    name: str
    unit: str
    nominal: float
    transform: Transform = field(default_factory=Transform)

    def __post_init__(self) -> None:
        _name('inputs.name', self.name)
        if not isinstance(self.unit, str):
            raise _err(f'inputs[{self.name}].unit', f'expected a string, got {self.unit!r}')
        object.__setattr__(self, 'nominal', _finite(f'inputs[{self.name}].nominal', self.nominal))
        if not isinstance(self.transform, Transform):
            raise _err(f'inputs[{self.name}].transform', 'expected a Transform')
        if self.transform.kind == 'power' and self.nominal <= 0.0:
            raise _err(f'inputs[{self.name}].nominal', 'must be > 0 with a power transform')

    def to_model(self, phys: float | np.ndarray) -> float | np.ndarray:
        """Model input ``u = f(phys) - f(nominal)`` from an engineering value."""
        return self.transform.apply(phys) - self.transform.apply(self.nominal)

    def from_model(self, u: float | np.ndarray) -> float | np.ndarray:
        """Engineering value ``f^-1(u + f(nominal))`` from a model input deviation."""
        return self.transform.inverse(np.asarray(u) + self.transform.apply(self.nominal))


@dataclass(frozen=True)
class OutputSpec:
    """One controlled output: ``name``, engineering ``unit`` and ``nominal`` value."""

    name: str
    unit: str
    nominal: float

    def __post_init__(self) -> None:
        _name('outputs.name', self.name)
        if not isinstance(self.unit, str):
            raise _err(f'outputs[{self.name}].unit', f'expected a string, got {self.unit!r}')
        object.__setattr__(self, 'nominal', _finite(f'outputs[{self.name}].nominal',
                                                    self.nominal))


@dataclass(frozen=True)
class ChannelSpec:
    """One SISO transfer function from ``input`` to ``output`` (see module docstring).

    ``ts`` is required for ``form='discrete'`` and must be None for ``'continuous'``.
    ``noise`` (``{'C': [...], 'D': [...]}``), ``std`` (``{'num': [...], 'den': [...]}``),
    ``fit_percent`` are optional metadata kept through load/save; the MPC ignores them.
    """

    output: str
    input: str
    form: str
    num: tuple[float, ...]
    den: tuple[float, ...]
    delay_s: float = 0.0
    ts: float | None = None
    noise: Mapping[str, tuple[float, ...]] | None = None
    std: Mapping[str, tuple[float, ...]] | None = None
    fit_percent: float | None = None

    def __post_init__(self) -> None:
        key = f'channels[{self.output}<-{self.input}]'
        _name(f'{key}.output', self.output)
        _name(f'{key}.input', self.input)
        if self.form not in _FORMS:
            raise _err(f'{key}.form', f'must be one of {_FORMS}, got {self.form!r}')
        num = _coeffs(f'{key}.num', self.num)
        den = _coeffs(f'{key}.den', self.den)
        if den[0] == 0.0:
            raise _err(f'{key}.den', 'leading coefficient must be non-zero')
        if all(c == 0.0 for c in num):
            raise _err(f'{key}.num', 'all coefficients are zero (leave the channel out)')
        if self.form == 'continuous':
            first = next(i for i, c in enumerate(num) if c != 0.0)
            if len(num) - first > len(den):
                raise _err(f'{key}.num', 'improper transfer function (degree num > degree den)')
            if self.ts is not None:
                raise _err(f'{key}.ts', 'only discrete channels take a sample time')
        else:
            if self.ts is None:
                raise _err(f'{key}.ts', 'discrete channels need their sample time ts')
            ts = _finite(f'{key}.ts', self.ts)
            if ts <= 0.0:
                raise _err(f'{key}.ts', f'must be > 0, got {ts}')
            object.__setattr__(self, 'ts', ts)
        delay = _finite(f'{key}.delay_s', self.delay_s)
        if delay < 0.0:
            raise _err(f'{key}.delay_s', f'must be >= 0, got {delay}')
        object.__setattr__(self, 'num', num)
        object.__setattr__(self, 'den', den)
        object.__setattr__(self, 'delay_s', delay)
        object.__setattr__(self, 'noise', _coeff_map(f'{key}.noise', self.noise, ('C', 'D')))
        object.__setattr__(self, 'std', _coeff_map(f'{key}.std', self.std, ('num', 'den')))
        if self.fit_percent is not None:
            object.__setattr__(self, 'fit_percent',
                               _finite(f'{key}.fit_percent', self.fit_percent))

    @property
    def label(self) -> str:
        """``'<output><-<input>'``, used in messages and state labels."""
        return f'{self.output}<-{self.input}'


def _coeff_map(key: str, value: Any, keys: tuple[str, ...]
               ) -> Mapping[str, tuple[float, ...]] | None:
    if value is None:
        return None
    if not isinstance(value, Mapping):
        raise _err(key, f'expected a mapping with keys {keys}, got {value!r}')
    unknown = set(value) - set(keys)
    if unknown:
        raise _err(key, f'unknown key(s) {sorted(unknown)}; allowed {list(keys)}')
    return {k: _coeffs(f'{key}.{k}', v) for k, v in value.items()}


@dataclass(frozen=True)
class ModelSpec:
    """A complete MIMO model: sample time, ordered inputs and outputs, SISO channels.

    Raises
    ------
    ModelFileError
        Duplicate names, channels naming unknown signals, duplicate (output, input) pairs,
        an output or input with no channel at all, or a non-positive ``ts``.
    """

    name: str
    ts: float
    inputs: tuple[InputSpec, ...]
    outputs: tuple[OutputSpec, ...]
    channels: tuple[ChannelSpec, ...]
    description: str = ''
    provenance: Mapping[str, Any] = field(default_factory=dict)
    allow_unstable: bool = False

    def __post_init__(self) -> None:
        _name('name', self.name)
        if not isinstance(self.allow_unstable, bool):
            raise _err('allow_unstable', f'expected true or false, got {self.allow_unstable!r}')
        ts = _finite('ts', self.ts)
        if ts <= 0.0:
            raise _err('ts', f'must be > 0, got {ts}')
        object.__setattr__(self, 'ts', ts)
        for key, items, cls in (('inputs', self.inputs, InputSpec),
                                ('outputs', self.outputs, OutputSpec),
                                ('channels', self.channels, ChannelSpec)):
            items = tuple(items)
            if not items:
                raise _err(key, 'must not be empty')
            for i, item in enumerate(items):
                if not isinstance(item, cls):
                    raise _err(f'{key}[{i}]', f'expected {cls.__name__}, got {type(item)}')
            object.__setattr__(self, key, items)
        for key, names in (('inputs', self.input_names), ('outputs', self.output_names)):
            dup = {n for n in names if names.count(n) > 1}
            if dup:
                raise _err(key, f'duplicate name(s) {sorted(dup)}')
        pairs = []
        for i, ch in enumerate(self.channels):
            if ch.output not in self.output_names:
                raise _err(f'channels[{i}].output',
                           f'{ch.output!r} is not an output {list(self.output_names)}')
            if ch.input not in self.input_names:
                raise _err(f'channels[{i}].input',
                           f'{ch.input!r} is not an input {list(self.input_names)}')
            if (ch.output, ch.input) in pairs:
                raise _err(f'channels[{i}]', f'duplicate channel {ch.label}')
            pairs.append((ch.output, ch.input))
        for name in self.output_names:
            if all(o != name for o, _ in pairs):
                raise _err('channels', f'output {name!r} has no channel: it cannot be controlled')
        for name in self.input_names:
            if all(j != name for _, j in pairs):
                raise _err('channels', f'input {name!r} has no channel: it moves nothing')
        if not isinstance(self.description, str):
            raise _err('description', 'expected a string')
        if not isinstance(self.provenance, Mapping):
            raise _err('provenance', 'expected a mapping')

    @property
    def input_names(self) -> tuple[str, ...]:
        """Input names in MPC order."""
        return tuple(i.name for i in self.inputs)

    @property
    def output_names(self) -> tuple[str, ...]:
        """Output names in MPC order."""
        return tuple(o.name for o in self.outputs)

    @property
    def n_inputs(self) -> int:
        """Number of inputs."""
        return len(self.inputs)

    @property
    def n_outputs(self) -> int:
        """Number of outputs."""
        return len(self.outputs)

    def channel(self, output: str, input: str) -> ChannelSpec | None:  # noqa: A002
        """The channel from ``input`` to ``output`` or None when it is zero."""
        for ch in self.channels:
            if ch.output == output and ch.input == input:
                return ch
        return None

    def input_nominal(self) -> np.ndarray:
        """Nominal inputs, engineering units, shape (n_inputs,)."""
        return np.array([i.nominal for i in self.inputs])

    def output_nominal(self) -> np.ndarray:
        """Nominal outputs, engineering units, shape (n_outputs,)."""
        return np.array([o.nominal for o in self.outputs])

    @cached_property
    def _input_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(exponent, is_power, f(nominal)) per input; identity has exponent 1 (x**1 == x)."""
        exps = np.array([i.transform.exponent for i in self.inputs])
        power = np.array([i.transform.kind == 'power' for i in self.inputs])
        f_nom = np.power(self.input_nominal(), exps)
        return exps, power, f_nom

    def inputs_to_model(self, phys: np.ndarray) -> np.ndarray:
        """Model input deviations ``u = f(phys) - f(nominal)``; shape (..., n_inputs).

        Vectorised form of :meth:`InputSpec.to_model` (the controllers call it every step).
        """
        exps, power, f_nom = self._input_arrays
        x = np.asarray(phys, dtype=float)
        if x.shape[-1:] != (self.n_inputs,):
            raise ValueError(f'phys: expected shape (..., {self.n_inputs}), got {x.shape}')
        if np.any(power & (x <= 0.0)):
            raise ValueError(f'phys: power transform needs values > 0, got {x!r}')
        return np.power(x, exps) - f_nom

    def inputs_from_model(self, u: np.ndarray) -> np.ndarray:
        """Engineering inputs from model input deviations ``u``; shape (..., n_inputs)."""
        exps, power, f_nom = self._input_arrays
        v = np.asarray(u, dtype=float)
        if v.shape[-1:] != (self.n_inputs,):
            raise ValueError(f'u: expected shape (..., {self.n_inputs}), got {v.shape}')
        v = v + f_nom
        if np.any(power & (v <= 0.0)):
            raise ValueError(f'u: outside the power transform range, got {u!r}')
        return np.power(v, 1.0 / exps)


_TOP_KEYS = ('schema', 'name', 'description', 'ts', 'inputs', 'outputs', 'channels',
             'provenance', 'allow_unstable')
_INPUT_KEYS = ('name', 'unit', 'nominal', 'transform')
_OUTPUT_KEYS = ('name', 'unit', 'nominal')
_CHANNEL_KEYS = ('output', 'input', 'form', 'num', 'den', 'delay_s', 'ts', 'noise', 'std',
                 'fit_percent')


_mapping = _CHECKS.mapping


def _list(key: str, value: Any) -> list[Any]:
    if not isinstance(value, list) or not value:
        raise _err(key, 'expected a non-empty list')
    return value


_wrap = _CHECKS.build


def model_from_dict(data: Mapping[str, Any]) -> ModelSpec:
    """Build a :class:`ModelSpec` from a parsed ``tse-model/1`` mapping.

    Raises
    ------
    ModelFileError
        On any schema violation; the message names the key path.
    """
    top = _mapping('<root>', data, _TOP_KEYS, ('schema', 'name', 'ts', 'inputs', 'outputs',
                                                'channels'))
    if top['schema'] != SCHEMA:
        raise _err('schema', f'expected {SCHEMA!r}, got {top["schema"]!r}')
    inputs = []
    for i, raw in enumerate(_list('inputs', top['inputs'])):
        key = f'inputs[{i}]'
        m = _mapping(key, raw, _INPUT_KEYS, ('name', 'unit', 'nominal'))
        t = _mapping(f'{key}.transform', m.get('transform', {'kind': 'identity'}),
                     ('kind', 'exponent'), ('kind',))
        transform = _wrap(key, Transform, kind=t['kind'], exponent=t.get('exponent', 1.0))
        inputs.append(_wrap(key, InputSpec, name=m['name'], unit=m['unit'],
                            nominal=m['nominal'], transform=transform))
    outputs = []
    for i, raw in enumerate(_list('outputs', top['outputs'])):
        key = f'outputs[{i}]'
        m = _mapping(key, raw, _OUTPUT_KEYS, _OUTPUT_KEYS)
        outputs.append(_wrap(key, OutputSpec, name=m['name'], unit=m['unit'],
                             nominal=m['nominal']))
    channels = []
    for i, raw in enumerate(_list('channels', top['channels'])):
        key = f'channels[{i}]'
        m = _mapping(key, raw, _CHANNEL_KEYS, ('output', 'input', 'form', 'num', 'den'))
        channels.append(_wrap(key, ChannelSpec, output=m['output'], input=m['input'],
                              form=m['form'], num=m['num'], den=m['den'],
                              delay_s=m.get('delay_s', 0.0), ts=m.get('ts'),
                              noise=m.get('noise'), std=m.get('std'),
                              fit_percent=m.get('fit_percent')))
    provenance = top.get('provenance') or {}
    description = top.get('description') or ''
    spec = ModelSpec(name=top['name'], ts=top['ts'], inputs=tuple(inputs),
                     outputs=tuple(outputs), channels=tuple(channels),
                     description=description, provenance=provenance,
                     allow_unstable=top.get('allow_unstable', False))
    check_model_size(spec)
    check_model_stability(spec)
    return spec


def _leading_zeros(coeffs: tuple[float, ...]) -> int:
    return next(i for i, c in enumerate(coeffs) if c != 0.0)


def _channel_order(ch: ChannelSpec) -> int:
    """Number of poles of the channel's delay-free part (its state count)."""
    if ch.form == 'continuous':
        return len(ch.den) - 1
    return max(len(ch.den) - 1, len(ch.num) - _leading_zeros(ch.num))


def _channel_delay_s(ch: ChannelSpec) -> float:
    """Dead time of the channel (s); leading zeros of a discrete ``num`` beyond the one ZOH
    delay count as dead time."""
    if ch.form == 'discrete':
        return ch.delay_s + max(_leading_zeros(ch.num) - 1, 0) * ch.ts
    return ch.delay_s


def check_model_size(spec: ModelSpec, ts: float | None = None) -> None:
    """Refuse a model too large to realise quickly (see the module docstring for the limits).

    Parameters
    ----------
    spec : ModelSpec
    ts : float, optional
        Sample time the model will be realised at (s); default ``spec.ts``.

    Raises
    ------
    ModelFileError
        The message names the channel (``channels[i] (output<-input)``), the size and the
        limit.
    """
    ts = spec.ts if ts is None else _finite('ts', ts)
    at = f' at ts {ts:g} s'
    register = {name: 0 for name in spec.input_names}
    states = 0
    for i, ch in enumerate(spec.channels):
        key = f'channels[{i}] ({ch.label})'
        order = _channel_order(ch)
        if order > MAX_ORDER:
            raise _err(key, f'order {order} is more than the maximum {MAX_ORDER} (MAX_ORDER)')
        delay_s = _channel_delay_s(ch)
        samples = delay_s / ts      # may be inf for an absurd ratio: compare before ceil
        if samples > MAX_DELAY_SAMPLES:
            raise _err(key, f'dead time {delay_s:g} s is {samples:.6g} samples{at}, more than '
                       f'the maximum {MAX_DELAY_SAMPLES} samples (MAX_DELAY_SAMPLES)')
        register[ch.input] = max(register[ch.input], math.ceil(samples - 1e-9))
        states += order
    states += sum(register.values())
    if states > MAX_STATES:
        raise _err('channels', f'the realisation{at} would have {states} states (channel '
                   f'orders plus one delay register per input), more than the maximum '
                   f'{MAX_STATES} (MAX_STATES)')


def unstable_poles(ch: ChannelSpec) -> list[complex]:
    """Poles of ``ch`` that are not asymptotically stable (integrators included).

    Continuous: ``Re(s) >= 0``; discrete: ``|z| >= 1`` (``den`` in powers of ``q^-1`` is the
    polynomial in ``z`` of the same coefficients); both within a margin of 1e-9.
    """
    poles = np.roots(np.asarray(ch.den, dtype=float))
    if ch.form == 'continuous':
        bad = poles[poles.real > -_STABILITY_MARGIN]
    else:
        bad = poles[np.abs(poles) > 1.0 - _STABILITY_MARGIN]
    return [complex(p) for p in bad]


def _fmt_poles(poles: list[complex]) -> str:
    return '[' + ', '.join(f'{p.real:.6g}' if abs(p.imag) < 1e-12 else f'{p:.6g}'
                           for p in poles) + ']'


def check_model_stability(spec: ModelSpec) -> None:
    """Refuse a channel with a pole that is not stable unless ``spec.allow_unstable``.

    Raises
    ------
    ModelFileError
        Names the channel, its form, the poles and the opt-in key.
    """
    if spec.allow_unstable:
        return
    for i, ch in enumerate(spec.channels):
        bad = unstable_poles(ch)
        if bad:
            where = 'Re(s) >= 0' if ch.form == 'continuous' else '|z| >= 1'
            raise _err(f'channels[{i}] ({ch.label})',
                       f'{ch.form} pole(s) {_fmt_poles(bad)} are not stable ({where}); '
                       'if the plant really is unstable or integrating, say so with '
                       '`allow_unstable: true` at the top of the model file')


def model_to_dict(spec: ModelSpec) -> dict[str, Any]:
    """Plain ``tse-model/1`` mapping of ``spec`` (inverse of :func:`model_from_dict`)."""
    def transform(t: Transform) -> dict[str, Any]:
        return {'kind': t.kind} if t.kind == 'identity' else {'kind': t.kind,
                                                              'exponent': t.exponent}

    channels = []
    for ch in spec.channels:
        entry: dict[str, Any] = {'output': ch.output, 'input': ch.input, 'form': ch.form}
        if ch.ts is not None:
            entry['ts'] = ch.ts
        entry.update(num=list(ch.num), den=list(ch.den), delay_s=ch.delay_s)
        for key in ('noise', 'std'):
            value = getattr(ch, key)
            if value is not None:
                entry[key] = {k: list(v) for k, v in value.items()}
        if ch.fit_percent is not None:
            entry['fit_percent'] = ch.fit_percent
        channels.append(entry)
    return {
        'schema': SCHEMA,
        'name': spec.name,
        'description': spec.description,
        'ts': spec.ts,
        'inputs': [{'name': i.name, 'unit': i.unit, 'nominal': i.nominal,
                    'transform': transform(i.transform)} for i in spec.inputs],
        'outputs': [{'name': o.name, 'unit': o.unit, 'nominal': o.nominal}
                    for o in spec.outputs],
        'channels': channels,
        'provenance': dict(spec.provenance),
        **({'allow_unstable': True} if spec.allow_unstable else {}),
    }


def models_dir() -> Path:
    """Directory of the model files shipped with the package (``tse_mpc/models``)."""
    return Path(__file__).resolve().parent / 'models'


def resolve_model_path(path_or_name: str | Path) -> Path:
    """Path of a model file given either a path or a shipped model name.

    ``'thesis_ch6'`` resolves to ``models/thesis_ch6.yaml``; anything that names an existing
    file is taken as a path.

    Raises
    ------
    FileNotFoundError
        Neither a file nor a shipped model of that name exists.
    """
    candidate = Path(path_or_name).expanduser()
    if candidate.is_file():
        return candidate
    shipped = models_dir() / f'{Path(str(path_or_name)).stem}.yaml'
    if candidate.suffix in ('', '.yaml') and candidate.parent == Path('.') and shipped.is_file():
        return shipped
    names = sorted(p.stem for p in models_dir().glob('*.yaml'))
    raise FileNotFoundError(f'model file {str(path_or_name)!r} not found '
                            f'(neither a file nor a shipped model; shipped: {names})')


def load_model_file(path_or_name: str | Path) -> ModelSpec:
    """Read and validate a ``tse-model/1`` YAML file.

    Parameters
    ----------
    path_or_name : str or Path
        A file path or the name of a shipped model (e.g. ``'thesis_ch6'``).

    Returns
    -------
    ModelSpec

    Raises
    ------
    FileNotFoundError
        No such file or shipped model.
    ModelFileError
        Invalid YAML or a schema violation (message names the file and the key).
    """
    return load_checked_yaml(resolve_model_path(path_or_name), model_from_dict, ModelFileError)


def save_model_file(spec: ModelSpec, path: str | Path) -> Path:
    """Write ``spec`` as a ``tse-model/1`` YAML file; returns the path written.

    Floats are written with full precision (``repr``), so load(save(spec)) == spec.
    """
    if not isinstance(spec, ModelSpec):
        raise TypeError(f'spec: expected ModelSpec, got {type(spec).__name__}')
    path = Path(path)
    text = yaml.safe_dump(model_to_dict(spec), sort_keys=False, default_flow_style=None,
                          width=96)
    path.write_text(text, encoding='utf-8')
    return path
