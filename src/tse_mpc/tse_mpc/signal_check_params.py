"""Declared parameters of the flat-line and rate-of-change checks of a controlled variable.

One home for the ``<prefix>_flatline_timeout_s``, ``<prefix>_flatline_band_<unit>`` and
``<prefix>_max_rate_<unit>_s`` parameters that every controller node declares for T_m (and
the 2x2 nodes for P_m), mapped onto :class:`tse_mpc.measurement_guard.SignalChecks`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from tse_bringup.base_node import ParamSpec
from tse_mpc.measurement_guard import SignalChecks

__all__ = ['CheckedSignal', 'MELT_TEMPERATURE', 'MELT_PRESSURE']


@dataclass(frozen=True)
class CheckedSignal:
    """Names, unit and defaults of the checks of one controlled variable."""

    prefix: str                # tm, pm
    label: str                 # T_m, P_m
    unit: str                  # degC, psi
    suffix: str                # c, psi (parameter-name unit)
    flatline_timeout_s: float
    flatline_band: float
    max_rate_per_s: float
    band_note: str = ''
    rate_note: str = ''

    def specs(self) -> list[ParamSpec]:
        """The three declared parameters, with descriptions, units and ranges."""
        p, lab, u = self.prefix, self.label, self.unit
        return [
            ParamSpec(f'{p}_flatline_timeout_s', self.flatline_timeout_s,
                      f'a {lab} that stays within {p}_flatline_band_{self.suffix} for longer '
                      'than this is frozen (invalid; 0 = check off: noise-free simulations)',
                      's', 0.0, 3600.0),
            ParamSpec(f'{p}_flatline_band_{self.suffix}', self.flatline_band,
                      f'change of {lab} that still counts as frozen (0 = bit-identical)'
                      + self.band_note, u, 0.0, 1000.0),
            ParamSpec(f'{p}_max_rate_{self.suffix}_s', self.max_rate_per_s,
                      f'fastest real change of {lab}; a faster jump latches {lab} invalid '
                      'until it returns or ~/reset (0 = check off)' + self.rate_note,
                      f'{u}/s', 0.0, 1e6),
        ]

    def checks(self, p: dict[str, Any]) -> SignalChecks:
        """The checks of the parameter set ``p``."""
        return SignalChecks(p[f'{self.prefix}_flatline_timeout_s'],
                            p[f'{self.prefix}_flatline_band_{self.suffix}'],
                            p[f'{self.prefix}_max_rate_{self.suffix}_s'])

    def keys(self) -> set[str]:
        """Names of the three parameters."""
        return {s.name for s in self.specs()}


# T_m moves a few tenths of a degree per second at most; 5 degC/s is far above any real move.
MELT_TEMPERATURE = CheckedSignal('tm', 'T_m', 'degC', 'c', 30.0, 0.0, 5.0)
# The MPC reads the EWMA-filtered P_m: a stuck raw sensor reaches the filter output only
# gradually, so the band is 0.2 psi (no false flat-line in an hour of simulated noise); a die
# blockage jumps the raw pressure by 100 psi at once and must stay accepted.
MELT_PRESSURE = CheckedSignal('pm', 'P_m', 'psi', 'psi', 30.0, 0.2, 2000.0,
                              band_note=': a stuck raw sensor reaches the filtered value only '
                              'gradually', rate_note=' (a die blockage jumps 100 psi at once)')
