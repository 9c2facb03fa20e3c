"""Shared fixtures of the tse_sim plant-core tests."""
from __future__ import annotations

from types import SimpleNamespace

import control
import numpy as np
import pytest

from tse_sim.plant import Commands, ExtruderPlant, Measurements
from tse_sim.profile import PlantProfile, load_profile

#: Actuators that follow their commands at once (no lag, no rate limit, no offset), so that a
#: plant step response is exactly the transfer function's.
IDEAL_ACTUATORS = {
    'drive.time_constant_s': 0.0,
    'drive.rate_limit_rpm_s': 1.0e6,
    'drive.speed_offset_rpm': 0.0,
    'feeder.time_constant_s': 0.0,
}


@pytest.fixture(scope='session')
def ch6() -> PlantProfile:
    return load_profile('thesis_ch6')


@pytest.fixture(scope='session')
def ch6_ideal() -> PlantProfile:
    return load_profile('thesis_ch6', IDEAL_ACTUATORS)


@pytest.fixture(scope='session')
def ch7_ideal() -> PlantProfile:
    return load_profile('thesis_ch7', IDEAL_ACTUATORS)


def run(plant: ExtruderPlant, cmd: Commands | None, seconds: float) -> list[Measurements]:
    """Step ``plant`` for ``seconds`` holding ``cmd``; return every measurement."""
    n = int(round(seconds / plant.dt_s))
    ys = [plant.step(cmd)]
    ys.extend(plant.step() for _ in range(n - 1))
    return ys


def series(ys: list[Measurements], name: str) -> np.ndarray:
    """One field of a list of measurements as an array."""
    return np.array([getattr(y, name) for y in ys], dtype=float)


def tf_step(num: list[float], den: list[float], t: np.ndarray) -> np.ndarray:
    """Analytic unit step response of num/den (python-control), at times ``t`` (t[0] = 0)."""
    return control.step_response(control.tf(num, den), t).outputs


def fraction_time(t: np.ndarray, y: np.ndarray, frac: float) -> float:
    """First time the normalised response (y - y[0]) / (y[-1] - y[0]) reaches ``frac``."""
    d = (y - y[0]) / (y[-1] - y[0])
    i = int(np.argmax(d >= frac))
    assert d[i] >= frac
    return float(t[i])


@pytest.fixture(scope='session')
def sim() -> SimpleNamespace:
    """The helpers above, for the test modules (conftest cannot be imported by name)."""
    return SimpleNamespace(run=run, series=series, tf_step=tf_step,
                           fraction_time=fraction_time, IDEAL_ACTUATORS=IDEAL_ACTUATORS)
