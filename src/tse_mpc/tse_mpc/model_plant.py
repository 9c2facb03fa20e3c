"""The fuzzy global T_m model of thesis eq. 7.3 as a noise-free plant for the closed loop.

:class:`ModelPlant` has the ``reset`` / ``step`` / ``held_commands`` of
:class:`tse_sim.plant.ExtruderPlant` that :func:`tse_mpc.closed_loop.run_closed_loop` needs,
with the screw speed following its command at once (no drive lag, no offset) and T_m the
output of :class:`tse_mpc.multimodel.GlobalModel`: the structure of the ``thesis_ch7`` plant
without its noise, disturbances and actuator dynamics (tests, quick studies).
"""
from __future__ import annotations

from dataclasses import dataclass

from tse_mpc.memberships import RegimeMemberships
from tse_mpc.multimodel import GlobalModel, MultimodelSpec

__all__ = ['ModelCommands', 'ModelMeasurements', 'ModelPlant']


@dataclass(frozen=True)
class ModelCommands:
    """Screw-speed command N (rpm) and feed-rate set-point F (kg/h; the model ignores F)."""

    screw_speed_rpm: float
    feed_rate_kg_h: float = 6.0


@dataclass(frozen=True)
class ModelMeasurements:
    """T_m (degC) and N (rpm) at ``time_s`` (s)."""

    time_s: float
    die_melt_temperature_c: float
    screw_speed_rpm: float


class ModelPlant:
    """Eq. 7.3 driven by the commanded screw speed, stepped every ``dt_s``.

    Parameters
    ----------
    spec : MultimodelSpec
        Local models (Table 7.1 for ``thesis_ch7``).
    speed_rpm : float
        Rest point the plant starts at (rpm).
    dt_s : float
        Plant step (s); the local models are re-sampled to it.
    memberships : RegimeMemberships, optional
        Weights of eq. 7.3 (default: the spec's triangular ones).
    """

    def __init__(self, spec: MultimodelSpec, speed_rpm: float = 140.0, dt_s: float = 0.1,
                 memberships: RegimeMemberships | None = None) -> None:
        self.model = GlobalModel(spec, memberships, dt_s=dt_s)
        self.dt_s = self.model.dt_s
        self._rest = ModelCommands(float(speed_rpm))
        self.held_commands = self._rest
        self.time_s = 0.0
        self.received: list[float] = []      # every screw-speed command accepted (rpm)

    def reset(self) -> ModelMeasurements:
        """Back to the rest point (steady state at its speed)."""
        self.held_commands = self._rest
        self.time_s = 0.0
        self.received = []
        n = self._rest.screw_speed_rpm
        return ModelMeasurements(0.0, self.model.reset(n), n)

    def step(self, cmd: ModelCommands | None = None) -> ModelMeasurements:
        """One step under ``cmd`` (None keeps the held one); the measurements after it."""
        if cmd is not None:
            self.held_commands = cmd
            self.received.append(cmd.screw_speed_rpm)
        n = self.held_commands.screw_speed_rpm
        y = self.model.step(n)
        self.time_s += self.dt_s
        return ModelMeasurements(self.time_s, y, n)
