"""Excitation player: rate-limited play, safe-band and operator aborts, return to nominal."""

import numpy as np
import pytest

from tse_ident import excitation_design as xd
from tse_ident.excitation_player import ChannelPlan, ExcitationPlayer, SafeBand

SPEED = 'drive/screw_speed/command'
FEED = 'feeder/feed_rate/command'


def speed_plan(values=(120.0, 160.0, 120.0), hold=60.0):
    return ChannelPlan(SPEED, xd.steps(values, hold, unit='rpm'), nominal=140.0,
                       rate_limit=5.0, lower=110.0, upper=170.0)


def run(player, t_end, dt=0.1, cv=None):
    out = []
    t = player._t_last
    while t < t_end and not player.finished:
        t = round(t + dt, 9)
        out.append((t, player.step(t, cv(t) if cv else None)))
    return out


def test_commands_follow_sequence_within_rate_limit_and_return():
    p = ExcitationPlayer([speed_plan()])
    p.start(0.0)
    steps = run(p, 400.0)
    cmd = np.array([s.commands[SPEED] for _, s in steps])
    assert np.max(np.abs(np.diff(np.r_[140.0, cmd]))) <= 5.0 * 0.1 + 1e-12
    t = np.array([t for t, _ in steps])
    # 140 -> 120 takes 4 s at 5 rpm/s, then holds; 120 -> 160 takes 8 s
    assert cmd[t == 4.0][0] == pytest.approx(120.0)
    assert cmd[t == 30.0][0] == 120.0 and cmd[t == 90.0][0] == 160.0
    assert steps[-1][1].state == 'done' and cmd[-1] == 140.0
    assert t[-1] == pytest.approx(180.0 + 4.0 - 0.1)       # 120 -> 140 from the t=180 step
    prog = [s.progress for _, s in steps]
    assert prog[-1] == 1.0 and np.all(np.diff(prog) >= 0)
    assert steps[900][1].value_index == 1


def test_start_from_measured_command_does_not_jump():
    p = ExcitationPlayer([speed_plan()])
    p.start(10.0, {SPEED: 150.0})
    s = p.step(10.1)
    assert s.commands[SPEED] == pytest.approx(149.5)


def test_operator_abort_ramps_to_nominal():
    p = ExcitationPlayer([speed_plan()])
    p.start(0.0)
    run(p, 70.0)                                            # now heading to 160
    before = p.commands[SPEED]
    p.abort('Ctrl-C')
    steps = run(p, 200.0)
    cmd = np.array([before] + [s.commands[SPEED] for _, s in steps])
    assert np.max(np.abs(np.diff(cmd))) <= 0.5 + 1e-12
    assert steps[-1][1].state == 'aborted' and steps[-1][1].reason == 'Ctrl-C'
    assert cmd[-1] == 140.0
    assert len(steps) == pytest.approx(abs(before - 140.0) / 0.5, abs=1)
    p.abort('again')                                        # no effect once finished
    assert p.reason == 'Ctrl-C'


def test_safe_band_violation_aborts_with_reason():
    band = SafeBand('die/melt_temperature', 205.0, 215.0)
    p = ExcitationPlayer([speed_plan()], [band])
    p.start(0.0)

    def cv(t):
        return {'die/melt_temperature': 211.0 if t < 50.0 else 216.5}

    steps = run(p, 300.0, cv=cv)
    states = [s.state for _, s in steps]
    first = states.index('aborting')
    assert steps[first][0] == pytest.approx(50.0)
    assert 'die/melt_temperature = 216.5 left its safe band [205, 215]' in steps[-1][1].reason
    assert states[-1] == 'aborted' and steps[-1][1].commands[SPEED] == 140.0
    # a NaN measurement is a violation too; a missing one is not
    assert band.violation(float('nan')) and band.violation(None) is None


def test_two_channels_and_metadata():
    feed = ChannelPlan(FEED, xd.stairs(6.0, 1.0, 2, 30.0, unit='kg/h'), 6.0, 0.1, 2.0, 10.0)
    p = ExcitationPlayer([speed_plan(hold=30.0), feed], return_to_nominal=False)
    p.start(0.0)
    steps = run(p, 1000.0, dt=1.0)
    f = np.array([s.commands[FEED] for _, s in steps])
    assert np.max(np.abs(np.diff(np.r_[6.0, f]))) <= 0.1 + 1e-12   # 0.1 kg/h per s
    assert steps[-1][1].state == 'done' and p.duration_s == 270.0
    m = p.metadata()
    assert m['channels'][1]['sequence']['values'] == [6, 7, 8, 7, 6, 5, 4, 5, 6]
    assert m['state'] == 'done' and m['t_start_s'] == 0.0


def test_plan_validation():
    with pytest.raises(ValueError, match='outside'):
        ChannelPlan(SPEED, xd.steps([100.0], 1.0), 140.0, 5.0, 110.0, 170.0)
    with pytest.raises(ValueError, match='rate_limit'):
        ChannelPlan(SPEED, xd.steps([120.0], 1.0), 140.0, 0.0, 110.0, 170.0)
    with pytest.raises(ValueError, match='nominal'):
        ChannelPlan(SPEED, xd.steps([120.0], 1.0), 100.0, 5.0, 110.0, 170.0)
    with pytest.raises(ValueError, match='duplicate'):
        ExcitationPlayer([speed_plan(), speed_plan()])
    with pytest.raises(RuntimeError, match='before start'):
        ExcitationPlayer([speed_plan()]).step(0.0)
