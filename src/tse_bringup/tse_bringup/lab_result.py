"""Melt-index lab results and the quality topics: one layout for every node and tool.

A lab result is the melt index (ASTM D1238, 190 degC, 2.16 kg) and the steady shear
viscosity at the extruder's 48 s^-1 of one container of extrudate, collected at the die
between ``sample_start_s`` and ``sample_end_s`` (ROS time of the line: sim time under
``use_sim_time``).  The result reaches the line long after the sample was taken (20 min in
the simulated lab), so every user aligns it to the sample window, never to its arrival.

On the wire it is a ``std_msgs/Float64MultiArray`` on :data:`LAB_RESULT_TOPIC` whose
``data`` is :data:`LAB_RESULT_FIELDS` in that order (the one label of ``layout.dim`` names
them, so ``ros2 topic echo`` is readable).  A standard type, so ``ros2 topic echo``, rosbag2
and the ``rosbags`` readers handle it without generated interfaces.  A result the lab could
not measure carries NaN in that field.

Plain Python: no rclpy import (the message is built by the caller from :meth:`to_array`).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ['LAB_RESULT_FIELDS', 'LAB_RESULT_LABEL', 'LAB_RESULT_TOPIC', 'LabResult',
           'TRUE_MELT_INDEX_TOPIC', 'TRUE_VISCOSITY_TOPIC', 'BLEND_COMMAND_TOPIC',
           'BLEND_TOPIC', 'LAB_MELT_INDEX_TOPIC', 'MELT_INDEX_TOPIC', 'MELT_INDEX_STD_TOPIC',
           'VISCOSITY_TOPIC', 'SOFT_SENSOR_STATUS_TOPIC', 'QUALITY_STATUS_TOPIC']

#: Lab results (``std_msgs/Float64MultiArray``, :data:`LAB_RESULT_FIELDS`).
LAB_RESULT_TOPIC = 'quality/lab/result'
#: The lab's melt index alone (``std_msgs/Float64``, g/10 min), published with the result:
#: for trends; it is stamped at arrival, so do not align models on it.
LAB_MELT_INDEX_TOPIC = 'quality/lab/melt_index'
#: Simulator truth at the die (``std_msgs/Float64``): melt index, g/10 min.  Only a
#: simulated line has it; benchmarks score estimates against it.
TRUE_MELT_INDEX_TOPIC = 'quality/true_melt_index'
#: Simulator truth at the die: steady shear viscosity at 48 s^-1, Pa*s.
TRUE_VISCOSITY_TOPIC = 'quality/true_viscosity'
#: Blend set-point: mass fraction of HDPE1 in the feed, 0-1 (``std_msgs/Float64``).
BLEND_COMMAND_TOPIC = 'feeder/blend/command'
#: Measured blend fed to the screw: mass fraction of HDPE1, 0-1.
BLEND_TOPIC = 'feeder/blend'
#: Soft-sensor estimate of the melt index at the die, g/10 min, 1 Hz.
MELT_INDEX_TOPIC = 'quality/melt_index'
#: Its 1-sigma uncertainty, g/10 min.
MELT_INDEX_STD_TOPIC = 'quality/melt_index/std'
#: Soft-sensor estimate of the viscosity at 48 s^-1, Pa*s.
VISCOSITY_TOPIC = 'quality/viscosity'
#: Soft-sensor status (``std_msgs/String``): ``ok``, ``hold: <reason>``, ...
SOFT_SENSOR_STATUS_TOPIC = 'quality/soft_sensor/status'
#: Quality controller status (``std_msgs/String``).
QUALITY_STATUS_TOPIC = 'quality/controller/status'

#: Order of the fields in the message's ``data``.
LAB_RESULT_FIELDS = ('sample_start_s', 'sample_end_s', 'melt_index_g_10min',
                     'viscosity_pa_s')
#: The label of the message's one ``layout.dim``.
LAB_RESULT_LABEL = ','.join(LAB_RESULT_FIELDS)


@dataclass(frozen=True)
class LabResult:
    """One lab result.

    Attributes
    ----------
    sample_start_s, sample_end_s : float
        The window the container was filled at the die, s of ROS time, start <= end.
    melt_index_g_10min : float
        Measured melt index, g/10 min (> 0, or NaN when not measured).
    viscosity_pa_s : float
        Measured steady shear viscosity at 48 s^-1, Pa*s (> 0, or NaN).

    Raises
    ------
    ValueError
        A non-finite or reversed window, or a measured value that is not positive.
    """

    sample_start_s: float
    sample_end_s: float
    melt_index_g_10min: float
    viscosity_pa_s: float = math.nan

    def __post_init__(self) -> None:
        a, b = self.sample_start_s, self.sample_end_s
        if not (math.isfinite(a) and math.isfinite(b)) or b < a:
            raise ValueError(f'lab result: sample window [{a!r}, {b!r}] s is not a finite, '
                             'ordered window')
        for name in ('melt_index_g_10min', 'viscosity_pa_s'):
            v = getattr(self, name)
            if not math.isnan(v) and not (math.isfinite(v) and v > 0.0):
                raise ValueError(f'lab result: {name}={v!r} must be > 0 (or NaN: not measured)')

    @property
    def sample_mid_s(self) -> float:
        """Middle of the sample window, s."""
        return 0.5 * (self.sample_start_s + self.sample_end_s)

    def to_array(self) -> list[float]:
        """The message's ``data``, in :data:`LAB_RESULT_FIELDS` order."""
        return [float(getattr(self, f)) for f in LAB_RESULT_FIELDS]

    @classmethod
    def from_array(cls, data: Sequence[float]) -> LabResult:
        """Decode a message's ``data``.

        Raises
        ------
        ValueError
            Wrong length or values (the message names what is wrong).
        """
        values = [float(v) for v in data]
        if len(values) != len(LAB_RESULT_FIELDS):
            raise ValueError(f'lab result: {len(values)} values, expected '
                             f'{len(LAB_RESULT_FIELDS)} ({LAB_RESULT_LABEL})')
        return cls(*values)
