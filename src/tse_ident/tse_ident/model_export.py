"""Identified models -> model files of schema tse-model/1 (read by the MPC), and back.

The YAML layout and its validation belong to :mod:`tse_mpc.model_file`; this module only
maps a :class:`~tse_ident.pem.PolyModel` to a :class:`~tse_mpc.model_file.ChannelSpec`:

* ``form='discrete'``: ``num = B`` and ``den = A F`` at the model's ``ts``; the delay is
  written as one leading zero (the ZOH sample) plus ``delay_s = (nk - 1) ts`` so the file
  reads like the continuous form; noise ``{C: C, D: A D}``; standard errors when the
  denominator is one estimated polynomial (A for ARX/ARMAX, F for OE/BJ).
* ``form='continuous'``: :func:`tse_ident.analysis.d2c` (ZOH inverse, dead time
  ``(nk - 1) ts``), as the thesis's eq. 6.5-6.8.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tse_mpc import model_file as mf

from .analysis import c2d, d2c
from .pem import PolyModel
from .preprocess import Transform

__all__ = [
    'ExportEntry',
    'build_model_spec',
    'channel_spec',
    'load_channel_model',
    'write_model_file',
]

_UNITS = {'screw_speed': 'rpm', 'feed_rate': 'kg/h', 'melt_temperature': 'degC',
          'melt_pressure': 'psi', 'torque': 'N*m', 'temperature': 'degC'}


def guess_unit(name: str) -> str:
    """Unit of a shared channel name (common.md), '' if unknown."""
    key = name.strip('/').split('/')[-1]
    if key == 'filtered':
        key = name.strip('/').split('/')[-2]
    return _UNITS.get(key, '')


def channel_spec(model: PolyModel, *, output: str, input: str,  # noqa: A002
                 form: str = 'discrete') -> mf.ChannelSpec:
    """The tse-model/1 channel for ``model`` from ``input`` to ``output``."""
    if form == 'continuous':
        c = d2c(model)
        return mf.ChannelSpec(output=output, input=input, form='continuous', num=c.num,
                              den=c.den, delay_s=c.delay_s, fit_percent=model.fit_percent)
    if form != 'discrete':
        raise ValueError(f"form must be 'discrete' or 'continuous', got {form!r}")
    shift = max(model.nk - 1, 0)
    num = model.B[shift:]
    num_std = model.B_std[shift:]
    den = np.convolve(model.A, model.F)
    std = None
    if model.nf == 0:
        std = {'num': tuple(num_std), 'den': tuple(model.A_std)}
    elif model.na == 0:
        std = {'num': tuple(num_std), 'den': tuple(model.F_std)}
    if std is not None and not all(np.isfinite(std['num'] + std['den'])):
        std = None
    noise = None
    if model.nc or model.nd or model.na:
        noise = {'C': tuple(model.C), 'D': tuple(np.convolve(model.A, model.D))}
    return mf.ChannelSpec(output=output, input=input, form='discrete', num=tuple(num),
                          den=tuple(den), delay_s=shift * model.ts, ts=model.ts, noise=noise,
                          std=std, fit_percent=model.fit_percent)


@dataclass(frozen=True)
class ExportEntry:
    """One identified channel with the signal descriptions it needs in the file.

    Attributes
    ----------
    model : PolyModel
    input_name, output_name : str
        Names in the model file (e.g. ``screw_speed``, ``melt_temperature``).
    input_nominal, output_nominal : float
        Nominal physical values (the zero of the deviations).
    transform : Transform
        Input transform used in the identification.
    input_unit, output_unit : str
    form : {'discrete', 'continuous'}
    """

    model: PolyModel
    input_name: str
    output_name: str
    input_nominal: float
    output_nominal: float
    transform: Transform = Transform()
    input_unit: str = ''
    output_unit: str = ''
    form: str = 'discrete'


def _mf_transform(t: Transform) -> mf.Transform:
    return mf.Transform(kind=t.kind, exponent=t.exponent)


def build_model_spec(entries: Sequence[ExportEntry], *, name: str, ts: float | None = None,
                     description: str = '',
                     provenance: Mapping[str, Any] | None = None) -> mf.ModelSpec:
    """A validated :class:`tse_mpc.model_file.ModelSpec` from identified channels.

    Inputs and outputs are listed in order of first appearance; an input (output) used by
    several channels must have the same nominal value and transform in each.

    Raises
    ------
    ValueError
        Conflicting descriptions of one signal; ``tse_mpc.model_file.ModelFileError`` for
        schema violations.
    """
    if not entries:
        raise ValueError('entries must not be empty')
    inputs: dict[str, mf.InputSpec] = {}
    outputs: dict[str, mf.OutputSpec] = {}
    channels = []
    for e in entries:
        ins = mf.InputSpec(name=e.input_name, unit=e.input_unit or guess_unit(e.input_name),
                           nominal=float(e.input_nominal), transform=_mf_transform(e.transform))
        outs = mf.OutputSpec(name=e.output_name,
                             unit=e.output_unit or guess_unit(e.output_name),
                             nominal=float(e.output_nominal))
        for store, spec in ((inputs, ins), (outputs, outs)):
            old = store.setdefault(spec.name, spec)
            if old != spec:
                raise ValueError(f'signal {spec.name!r} described twice differently: {old} vs '
                                 f'{spec}')
        channels.append(channel_spec(e.model, output=e.output_name, input=e.input_name,
                                     form=e.form))
    if ts is None:
        ts = entries[0].model.ts
    prov = {'tool': 'tse_ident'}
    prov.update(provenance or {})
    prov['channels'] = [{'channel': f'{e.output_name}<-{e.input_name}',
                         'structure': e.model.label, 'ts': e.model.ts,
                         'fit_percent': e.model.fit_percent,
                         'fit_one_step_percent': e.model.fit_one_step_percent,
                         'aic': e.model.aic if np.isfinite(e.model.aic) else None,
                         'fpe': e.model.fpe if np.isfinite(e.model.fpe) else None}
                        for e in entries]
    return mf.ModelSpec(name=name, ts=float(ts), inputs=tuple(inputs.values()),
                        outputs=tuple(outputs.values()), channels=tuple(channels),
                        description=description, provenance=prov)


def write_model_file(path: str | Path, entries: Sequence[ExportEntry], *, name: str,
                     ts: float | None = None, description: str = '',
                     provenance: Mapping[str, Any] | None = None) -> Path:
    """Build the spec (validated) and save it with ``tse_mpc.model_file.save_model_file``."""
    spec = build_model_spec(entries, name=name, ts=ts, description=description,
                            provenance=provenance)
    return mf.save_model_file(spec, path)


def load_channel_model(channel: mf.ChannelSpec, ts: float | None = None) -> PolyModel:
    """A :class:`PolyModel` (OE, or BJ with the file's noise model) of one channel.

    Continuous channels are discretised by ZOH at ``ts`` (required for them).
    """
    if channel.form == 'continuous':
        if ts is None:
            raise ValueError('ts is needed to discretise a continuous channel')
        B, F = c2d(channel.num, channel.den, ts, channel.delay_s)
        return PolyModel.from_polynomials('oe', ts, B=B, F=F)
    step = channel.ts
    extra = channel.delay_s / step
    nd = int(round(extra))
    if abs(extra - nd) > 1e-6:
        raise ValueError(f'{channel.label}: delay_s {channel.delay_s} is not a multiple of '
                         f'ts {step}')
    B = np.concatenate([np.zeros(nd), channel.num])
    F = np.asarray(channel.den, dtype=float)
    F = F / F[0]
    B = B / channel.den[0]
    if channel.noise:
        return PolyModel.from_polynomials('bj', step, B=B, F=F, C=channel.noise['C'],
                                          D=channel.noise['D'])
    return PolyModel.from_polynomials('oe', step, B=B, F=F)
