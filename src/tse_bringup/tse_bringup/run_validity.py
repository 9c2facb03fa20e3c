"""Checks of a scenario run on its own record: a run that fails them is invalid, not a result.

A closed-loop figure means something only when the record under it is whole. On a loaded
machine (load 6.8, ``tse scenario tm_step --rtf 50``) a run lost 2 % of its measurements, its
T_m ended at 874 s of the 910.6 s the simulator ran, the last 204 samples of several topics
shared one stamp, and the MPC stepped 730 times in 890 s with gaps up to 18.3 s, while its
metrics said zero violations and targets met. These checks read the run's bag (and what the
simulator and the runner report) and say pass or fail with their figures:

``controller_steps``
    The controller steps once per sample period of sim time (its ``status`` topic carries one
    message per step). Steps counted over the run against ``span / period``, the largest gap
    between steps (the run's edges included) and the steps that held (status ``hold_*``).
``sampling <topic>``
    Every 10 Hz measurement in time: samples against ``span * 10 Hz``, the largest gap, the
    longest run of samples sharing one stamp (a burst stamped without its clock).
``published_vs_recorded``
    The simulator's ``published_measurements`` counter (its diagnostics in the bag) against
    the measurement messages the bag holds up to that diagnostic's stamp.
``recorder_lost``
    The recorder's own count of messages lost before reception on the measurement topics
    (sequence gaps per publisher, its diagnostics in the bag).
``recorder_end``
    The bag's last measurement against the runner's end of the run (the graph is stopped only
    after the sim clock passed it) and against the simulator's final sim time.
``stamp_order``
    No measurement topic's stamps go backwards in write order and the recorder marked no clock
    discontinuity (two episodes in one bag).
``command_delivery <actuator>``
    Every change of the set-point the simulated actuator holds (its read-back topic) against
    the command it came from (the command topic, stamped with its publication time): how long
    after publication the plant applied it, and how many command changes never showed (a
    newer one arrived in the same plant step). The simulator's ``pacing_stall`` events in the
    bag (its process did not run; :mod:`tse_sim.pacing_stalls`) are counted beside it, and so
    are the late commands that waited across one; its ``late_command`` events
    (:mod:`tse_sim.command_latency`) split each late command's wall time into transport
    (publisher's write to this process's middleware) and queue (to the plant step).

Each threshold is a module constant with the reason next to it. No ROS import.
"""
from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tse_bringup.bag_reader import (read_bag_diagnostics, read_bag_series, read_bag_strings,
                                    stamp_reversals)

__all__ = ['Check', 'RunChecks', 'MEASUREMENT_TOPICS', 'STEP_COUNT_TOLERANCE',
           'STEP_GAP_PERIODS', 'SAMPLE_RATE_HZ', 'SAMPLE_COUNT_TOLERANCE', 'SAMPLE_GAP_S',
           'REPEATED_STAMP_RUN', 'RECORDED_LOSS_TOLERANCE', 'END_TOLERANCE_S',
           'SHUTDOWN_WALL_S', 'controller_steps_check', 'sampling_check',
           'published_vs_recorded_check', 'recorder_lost_check', 'recorder_end_check',
           'DELIVERY_LIMIT_S', 'ACTUATOR_TOPICS', 'stamp_order_check', 'command_delivery_check',
           'sim_final_from_log', 'check_run_bag']

# The simulator's measurement topics (tse_sim.plant.measurement_topics, relative), 10 Hz each.
MEASUREMENT_TOPICS = (
    'die/melt_temperature', 'die/melt_pressure', 'zone_a/melt_temperature',
    'zone_a/melt_pressure', 'zone_b/melt_pressure', 'drive/screw_speed', 'drive/torque',
    'feeder/feed_rate', 'barrel/zone1/temperature', 'barrel/zone2/temperature',
    'barrel/zone3/temperature', 'barrel/zone4/temperature', 'barrel/zone5/temperature')

# A timer on the sim clock fires once per period; the bag's edges can cost one step each.
# 2 % of a 900-step run is 18 missing steps: far more than the edges, far less than the 18 %
# the loaded run above lost.
STEP_COUNT_TOLERANCE = 0.02
# One late step moves into the next period (a 2-period gap); more means the inputs were held
# for whole periods while the plant went on.
STEP_GAP_PERIODS = 2.5
SAMPLE_RATE_HZ = 10.0
# The simulator publishes every 0.1 s step and the recorder stamps each with its step's time:
# nothing should be missing. 0.5 % (4.5 s in 900 s) leaves room only for the edges.
SAMPLE_COUNT_TOLERANCE = 0.005
# Two consecutive samples missing at most (0.3 s); a longer hole is interpolated over by the
# report's 1 s resampling without anybody seeing it.
SAMPLE_GAP_S = 0.35
# Samples sharing one stamp: the sample held before the clock started shares the first stamp
# with the first one (2). More is a burst stamped without its clock.
REPEATED_STAMP_RUN = 2
# Reliable DDS over loopback with a 5000-deep queue loses nothing. Allowed: one step of every
# topic at each edge (the diagnostic and the step it counts are not atomic) and 0.1 %.
RECORDED_LOSS_TOLERANCE = 0.001
# The runner stops the graph only after its sim clock passed the end, so the simulator had
# published up to then; the recorder drains DDS before it closes. 1 s = 10 samples of slack.
END_TOLERANCE_S = 1.0
# SIGINT reaches the simulator and the recorder together; the simulator may run on for up to
# this much wall time before its handler runs (times the real-time factor in sim time).
SHUTDOWN_WALL_S = 0.5
# The simulator applies a command at its next 0.1 s step; transport adds some ms of wall time
# (0.5 s of sim time at 50x for 10 ms). A command applied 1 s (10 plant steps) late lengthened
# the loop's dead time beyond the plant's: the run no longer tests the controller on the plant.
DELIVERY_LIMIT_S = 1.0
# The actuators of the simulator: command topic and the read-back of the set-point it holds.
ACTUATOR_TOPICS = (('drive/screw_speed/command', 'drive/screw_speed/setpoint'),
                   ('feeder/feed_rate/command', 'feeder/feed_rate/setpoint'))


@dataclass(frozen=True)
class Check:
    """One run check: its verdict, the figures it was taken on and its threshold with reason.

    ``passed`` None means not applicable (the run has no controller, no simulator, ...).
    """

    name: str
    passed: bool | None
    figures: dict[str, Any]
    threshold: str
    reason: str = ''

    def as_dict(self) -> dict[str, Any]:
        return {'name': self.name, 'passed': self.passed, 'figures': self.figures,
                'threshold': self.threshold, 'reason': self.reason}

    def describe(self) -> str:
        """One line: verdict, name and figures."""
        verdict = {True: 'pass', False: 'FAIL', None: 'n/a'}[self.passed]
        figs = ', '.join(f'{k}={_fmt(v)}' for k, v in self.figures.items())
        return f'{verdict} {self.name}: {figs} (threshold: {self.threshold})'


def _fmt(v: Any) -> str:
    return f'{v:.4g}' if isinstance(v, float) else str(v)


@dataclass
class RunChecks:
    """Every check of one run; the run is valid when none failed."""

    checks: list[Check] = field(default_factory=list)

    @property
    def valid(self) -> bool:
        return not self.failed()

    def failed(self) -> list[Check]:
        return [c for c in self.checks if c.passed is False]

    def as_dict(self) -> dict[str, Any]:
        return {c.name: c.as_dict() for c in self.checks}


def _round(x: float, digits: int = 3) -> float:
    return float(round(float(x), digits))


def _gaps(t: np.ndarray, start_s: float, end_s: float) -> np.ndarray:
    edges = np.concatenate(([start_s], t[(t >= start_s) & (t <= end_s)], [end_s]))
    return np.diff(edges)


def controller_steps_check(t_s: np.ndarray, start_s: float, end_s: float, period_s: float,
                           statuses: Sequence[str] = ()) -> Check:
    """Steps of a controller (stamps ``t_s`` in s of sim time) over ``[start_s, end_s]``.

    Fails when fewer or more than ``(1 -+ STEP_COUNT_TOLERANCE) * (end - start) / period``
    steps were taken, or when the largest gap between steps (from ``start_s`` and up to
    ``end_s`` included) exceeds ``STEP_GAP_PERIODS * period``.
    """
    if not (period_s > 0 and end_s > start_s):
        raise ValueError(f'period_s={period_s} must be > 0 and end_s={end_s} > '
                         f'start_s={start_s}')
    t = np.sort(np.asarray(t_s, dtype=float))
    inside = (t >= start_s) & (t <= end_s)
    steps = int(inside.sum())
    expected = (end_s - start_s) / period_s
    gaps = _gaps(t, start_s, end_s)
    largest = float(gaps.max()) if gaps.size else float('inf')
    texts = [s for s, k in zip(statuses, inside) if k] if len(statuses) == len(t) else []
    holds = sum(1 for s in texts if s.startswith('hold'))
    ok = (abs(steps - expected) <= STEP_COUNT_TOLERANCE * expected
          and largest <= STEP_GAP_PERIODS * period_s)
    return Check('controller_steps', bool(ok),
                 {'steps': steps, 'expected': _round(expected, 1),
                  'ratio': _round(steps / expected, 4), 'largest_gap_s': _round(largest),
                  'late_steps': int((gaps > 1.5 * period_s).sum()), 'holds': holds,
                  'period_s': float(period_s), 'span_s': _round(end_s - start_s, 1)},
                 f'steps within {STEP_COUNT_TOLERANCE:.0%} of span/period and largest gap '
                 f'<= {STEP_GAP_PERIODS:g} periods',
                 'a timer on the sim clock steps once per period; one late step makes a '
                 '2-period gap, more means the inputs were held while the plant went on')


def _longest_repeat(t_ns: np.ndarray) -> tuple[int, int]:
    """Longest run of equal stamps and how many samples are in runs longer than allowed."""
    if t_ns.size == 0:
        return 0, 0
    change = np.flatnonzero(np.diff(t_ns) != 0)
    bounds = np.concatenate(([0], change + 1, [t_ns.size]))
    runs = np.diff(bounds)
    return int(runs.max()), int(runs[runs > REPEATED_STAMP_RUN].sum())


def sampling_check(topic: str, t_ns: np.ndarray, start_s: float, end_s: float,
                   rate_hz: float = SAMPLE_RATE_HZ) -> Check:
    """One measurement topic (stamps in ns) over ``[start_s, end_s]`` of sim time."""
    t_ns = np.sort(np.asarray(t_ns, dtype=np.int64))
    t = t_ns * 1e-9
    sel = (t >= start_s) & (t <= end_s)
    n = int(sel.sum())
    expected = (end_s - start_s) * rate_hz
    gaps = _gaps(t, start_s, end_s)
    largest = float(gaps.max()) if gaps.size else float('inf')
    run, in_bursts = _longest_repeat(t_ns[sel])
    ok = (n >= (1.0 - SAMPLE_COUNT_TOLERANCE) * expected and largest <= SAMPLE_GAP_S
          and run <= REPEATED_STAMP_RUN)
    return Check(f'sampling {topic}', bool(ok),
                 {'samples': n, 'expected': _round(expected, 1),
                  'ratio': _round(n / expected, 4) if expected > 0 else float('nan'),
                  'largest_gap_s': _round(largest), 'longest_same_stamp': run,
                  'samples_in_bursts': in_bursts,
                  'first_s': _round(t[sel][0]) if n else None,
                  'last_s': _round(t[sel][-1]) if n else None},
                 f'>= {1 - SAMPLE_COUNT_TOLERANCE:.1%} of span x {rate_hz:g} Hz, largest gap '
                 f'<= {SAMPLE_GAP_S:g} s, at most {REPEATED_STAMP_RUN} samples on one stamp',
                 'every simulator step is published and stamped with its own sim time')


def published_vs_recorded_check(published: int | None, recorded: int, n_topics: int,
                                at_s: float | None = None) -> Check:
    """The simulator's published counter against the messages recorded up to the same time."""
    thr = (f'missing <= max(2 x {n_topics} topics, {RECORDED_LOSS_TOLERANCE:.1%} of '
           'published)')
    why = 'reliable DDS over loopback with a deep queue loses nothing; one step per edge'
    if published is None:
        return Check('published_vs_recorded', None, {'recorded': recorded,
                                                      'published': None}, thr,
                     'the simulator reported no published counter in the bag')
    missing = int(published) - int(recorded)
    allowed = max(2 * n_topics, RECORDED_LOSS_TOLERANCE * published)
    return Check('published_vs_recorded', bool(missing <= allowed),
                 {'published': int(published), 'recorded': int(recorded),
                  'missing': missing,
                  'missing_percent': _round(100.0 * missing / published, 3) if published
                  else 0.0, 'at_sim_s': None if at_s is None else _round(at_s)}, thr, why)


def recorder_lost_check(lost: Mapping[str, int] | None) -> Check:
    """The recorder's lost counters (topic -> messages) of the measurement topics."""
    thr = 'no message lost before reception on a measurement topic'
    if lost is None:
        return Check('recorder_lost', None, {'lost': None}, thr,
                     'the recorder reported no counters in the bag')
    total = int(sum(lost.values()))
    return Check('recorder_lost', total == 0,
                 {'lost': total, 'topics': {t: int(n) for t, n in sorted(lost.items()) if n}},
                 thr, "a gap in one publisher's sequence numbers is a sample that never "
                 'arrived (reliable DDS over loopback repairs every loss it can)')


def recorder_end_check(bag_end_s: float | None, run_end_s: float,
                       sim_final_s: float | None = None,
                       real_time_factor: float = 1.0) -> Check:
    """The bag's last measurement against the run's end and the simulator's final time."""
    allowance = max(END_TOLERANCE_S, SHUTDOWN_WALL_S * real_time_factor)
    figures: dict[str, Any] = {'bag_end_s': None if bag_end_s is None else _round(bag_end_s),
                               'run_end_s': _round(run_end_s),
                               'sim_final_s': None if sim_final_s is None
                               else _round(sim_final_s)}
    ok = bag_end_s is not None and bag_end_s >= run_end_s - END_TOLERANCE_S
    if bag_end_s is not None:
        figures['short_of_run_end_s'] = _round(run_end_s - bag_end_s)
    if sim_final_s is not None and bag_end_s is not None:
        figures['short_of_sim_final_s'] = _round(sim_final_s - bag_end_s)
        ok = ok and sim_final_s - bag_end_s <= allowance
    figures['shutdown_allowance_s'] = _round(allowance)
    return Check('recorder_end', bool(ok), figures,
                 f'bag end >= run end - {END_TOLERANCE_S:g} s and >= simulator final - '
                 f'max({END_TOLERANCE_S:g} s, {SHUTDOWN_WALL_S:g} s wall x real-time factor)',
                 'the graph stops after the run end; SIGINT reaches simulator and recorder '
                 'together')


def stamp_order_check(reversals: Mapping[str, Any], discontinuities: int) -> Check:
    """No measurement stamps going back in write order, no recorder clock discontinuity."""
    figures = {'topics_going_back': sorted(reversals), 'clock_discontinuities':
               int(discontinuities)}
    if reversals:
        worst = max(reversals.values(), key=lambda r: r.largest_back_s)
        figures['largest_back_s'] = _round(worst.largest_back_s)
    return Check('stamp_order', not reversals and not discontinuities, figures,
                 'no stamp going back, no clock discontinuity marked by the recorder',
                 'a restarted clock interleaves two episodes in one bag')


def command_delivery_check(name: str, command_t_s: np.ndarray, command_v: np.ndarray,
                           held_t_s: np.ndarray, held_v: np.ndarray,
                           limit_s: float = DELIVERY_LIMIT_S,
                           stalls: Sequence[tuple[float, float]] | None = None,
                           late_reports: Sequence[Mapping[str, Any]] | None = None) -> Check:
    """How late the plant applied each command (sim time, s), from the bag's two streams.

    Parameters
    ----------
    name : str
        Actuator, for the check's name (``drive/screw_speed``).
    command_t_s, command_v : ndarray
        The command topic: publication stamps (s of sim time) and values, in time order.
    held_t_s, held_v : ndarray
        The read-back of the set-point the actuator holds, one per plant step.
    limit_s : float
        Largest delay of a passing run.
    stalls : sequence of (sim time s, wall gap ms), optional
        The simulator's pacing stalls (its ``pacing_stall`` events); None: not known.
    late_reports : sequence of mappings, optional
        The simulator's ``late_command`` event details for this actuator (``transport_ms``,
        ``queue_ms``): where the wall time of each late command went; None: not known.

    Every change of the held value is matched with the latest command of that value published
    at or before it (exact: the simulator holds the double it received); its delay is the
    difference of the stamps. A change no command explains (a clamp of an out-of-range
    command) is counted as unmatched, a change of the command stream never held as
    coalesced (a newer command reached the same step). Fails when a delay exceeds
    ``limit_s``; passes with no command at all (nothing to deliver).
    """
    ct = np.asarray(command_t_s, dtype=float)
    cv = np.asarray(command_v, dtype=float)
    ht = np.asarray(held_t_s, dtype=float)
    hv = np.asarray(held_v, dtype=float)
    thr = f'every command held within {limit_s:g} s of sim time of its publication'
    why = ('the simulator applies a command at its next 0.1 s step; a later one lengthens the '
           "loop's dead time beyond the plant's")
    if ct.size == 0 or hv.size < 2:
        return Check(f'command_delivery {name}', True if ct.size == 0 else None,
                     {'commands': int(ct.size), 'held_changes': 0}, thr,
                     why if ct.size == 0 else 'no read-back of the held set-point in the bag')
    change = np.flatnonzero(np.diff(hv) != 0.0) + 1
    delays: list[float] = []
    spans: list[tuple[float, float]] = []       # (published, held) of each matched change
    unmatched = 0
    for i in change:
        same = np.flatnonzero((cv == hv[i]) & (ct <= ht[i] + 1e-9))
        if same.size == 0:
            unmatched += 1
            continue
        delays.append(float(ht[i] - ct[same[-1]]))
        spans.append((float(ct[same[-1]]), float(ht[i])))
    new_values = np.concatenate(([True], np.diff(cv) != 0.0))
    held_set = set(hv[change].tolist()) | {float(hv[0])}
    coalesced = int(sum(1 for v in cv[new_values] if float(v) not in held_set))
    d = np.asarray(delays)
    figures: dict[str, Any] = {
        'commands': int(ct.size), 'command_changes': int(new_values.sum()),
        'held_changes': int(change.size), 'coalesced': coalesced, 'unmatched': unmatched}
    if d.size:
        figures.update({'delay_p50_s': _round(float(np.percentile(d, 50))),
                        'delay_p99_s': _round(float(np.percentile(d, 99))),
                        'delay_max_s': _round(float(d.max())),
                        'late': int((d > limit_s).sum())})
    if stalls is not None:
        stall_t = np.asarray([t for t, _ in stalls], dtype=float)
        late_spans = [sp for sp, x in zip(spans, delays) if x > limit_s]
        figures.update({
            'simulator_stalls': int(stall_t.size),
            'largest_stall_ms': _round(max((g for _, g in stalls), default=0.0)),
            # a stall event is stamped where the plant stopped: inside [published, held]
            'late_across_a_stall': int(sum(
                1 for a, b in late_spans
                if np.any((stall_t >= a - 1e-6) & (stall_t <= b + 1e-6))))})
    if late_reports is not None:
        tr = [float(r['transport_ms']) for r in late_reports]
        qu = [float(r['queue_ms']) for r in late_reports]
        figures.update({
            'reported_late': len(tr),
            'late_mostly_in_transport': int(sum(1 for a, b in zip(tr, qu) if a > b)),
            'largest_transport_ms': _round(max(tr, default=0.0)),
            'largest_queue_ms': _round(max(qu, default=0.0))})
    ok = not d.size or float(d.max()) <= limit_s
    return Check(f'command_delivery {name}', bool(ok), figures, thr, why)


_SIM_FINAL = re.compile(r'stopping at sim time ([0-9.]+) s; published measurements (\d+)')


def sim_final_from_log(log_path: str | Path, node: str = 'extruder_sim'
                       ) -> tuple[float, int] | None:
    """The simulator's final sim time and published counter from its shutdown line."""
    path = Path(log_path)
    if not path.is_file():
        return None
    found = None
    for line in path.read_text(encoding='utf-8', errors='replace').splitlines():
        if line.startswith(f'[{node}]'):
            m = _SIM_FINAL.search(line)
            if m:
                found = (float(m.group(1)), int(m.group(2)))
    return found


def _abs(namespace: str, rel: str) -> str:
    return rel if rel.startswith('/') else f"{namespace.rstrip('/')}/{rel}"


def check_run_bag(bag_path: str | Path, namespace: str, *, run_start_s: float | None = None,
                  run_end_s: float | None = None, controller: str | None = None,
                  controller_period_s: float | None = None, has_simulator: bool = True,
                  sim_node: str = 'extruder_sim', sim_final: tuple[float, int] | None = None,
                  real_time_factor: float = 1.0,
                  topics: Sequence[str] = MEASUREMENT_TOPICS,
                  recorder: str = 'recorder') -> RunChecks:
    """Every check of a run's bag (see module docstring).

    Parameters
    ----------
    bag_path : str or Path
        The run's bag.
    namespace : str
        Graph namespace (``/tse``).
    run_start_s, run_end_s : float, optional
        Sim time (s, absolute) at which the runner started and ended the run; default the
        bag's first and last measurement.
    controller : str, optional
        Controller node name; its steps are found on ``<controller>/status`` or
        ``controller/status``. None: no controller check.
    controller_period_s : float, optional
        Its sample period; default the median interval of its steps.
    has_simulator : bool
        False (real plant drivers): no sampling, counter or end checks.
    sim_final : (float, int), optional
        The simulator's final sim time and published counter (its shutdown line).
    real_time_factor : float
    topics : sequence of str
        Measurement topics (relative), 10 Hz each.
    recorder : str
        The recorder's node name (its diagnostics and its clock discontinuity records).
    """
    out = RunChecks()
    want = [_abs(namespace, t) for t in topics]
    status_topics = []
    if controller:
        # the 2x2 nodes publish mpc/status (pi/status) whatever name the graph gives them
        status_topics = [_abs(namespace, f'{controller}/status'),
                         _abs(namespace, 'controller/status'), _abs(namespace, 'mpc/status'),
                         _abs(namespace, 'pi/status')]
    series = read_bag_series(bag_path, want) if has_simulator else {}
    present = {t: s for t, s in series.items() if len(s[0])}
    firsts = [s[0][0] * 1e-9 for s in present.values()]
    lasts = [s[0][-1] * 1e-9 for s in present.values()]
    start = run_start_s if run_start_s is not None else (min(firsts) if firsts else None)
    end = run_end_s if run_end_s is not None else (max(lasts) if lasts else None)
    if controller:
        strings = read_bag_strings(bag_path, status_topics)
        found = next((strings[t] for t in status_topics if t in strings), None)
        if found is None:
            out.checks.append(Check('controller_steps', None, {'topics': status_topics},
                                    'a status message per step',
                                    f'{controller} publishes no per-step status topic'))
        elif start is None or end is None or end <= start:
            out.checks.append(Check('controller_steps', False, {'steps': len(found[0])},
                                    'a status message per step',
                                    'the run has no time span'))
        else:
            t = found[0] * 1e-9
            period = controller_period_s
            if period is None:
                period = float(np.median(np.diff(t))) if t.size > 2 else 1.0
            out.checks.append(controller_steps_check(t, start, end, period, found[1]))
    if not has_simulator:
        return out
    out.checks.extend(_delivery_checks(bag_path, namespace))
    if start is None or end is None or end <= start:
        out.checks.append(Check('sampling', False, {'topics_with_samples': len(present)},
                                'samples on every measurement topic',
                                'the bag holds no measurement'))
        return out
    # A profile may leave a measurement out (published None): only the topics the bag holds
    # are checked; one missing altogether shows in the published counter.
    for t in want:
        if t in present:
            out.checks.append(sampling_check(t, present[t][0], start, end))
    diags = read_bag_diagnostics(bag_path, _abs(namespace, sim_node))
    published, recorded, at_s = None, 0, None
    for stamp, _msg, values in reversed(diags):
        if 'published_measurements' in values:
            published, at_s = int(values['published_measurements']), stamp * 1e-9
            recorded = int(sum(int((s[0] <= stamp).sum()) for s in present.values()))
            break
    if published is None:
        recorded = int(sum(len(s[0]) for s in present.values()))
    out.checks.append(published_vs_recorded_check(published, recorded, len(want), at_s))
    counters = read_bag_diagnostics(bag_path, _abs(namespace, f'{recorder}: topics'))
    lost = None
    if counters:
        values = counters[-1][2]
        lost = {t: int(values.get(f'lost {t}', 0)) for t in present}
    out.checks.append(recorder_lost_check(lost))
    bag_end = min(lasts)
    out.checks.append(recorder_end_check(bag_end, end, sim_final[0] if sim_final else None,
                                         real_time_factor))
    reversals = stamp_reversals(bag_path, want, tolerance_s=0.0)
    jumps = read_bag_strings(bag_path, [_abs(namespace, f'{recorder}/clock_discontinuity')])
    n_jumps = sum(len(v[0]) for v in jumps.values())
    out.checks.append(stamp_order_check(reversals, n_jumps))
    return out


def _delivery_checks(bag_path: str | Path, namespace: str) -> list[Check]:
    """``command_delivery`` of each simulated actuator whose read-back the bag holds."""
    pairs = [(_abs(namespace, c), _abs(namespace, h)) for c, h in ACTUATOR_TOPICS]
    streams = read_bag_series(bag_path, [t for pair in pairs for t in pair])
    stalls, late = _simulator_reports(bag_path, namespace)
    checks = []
    for (cmd, held), (rel, _) in zip(pairs, ACTUATOR_TOPICS):
        if held not in streams:
            continue
        ct, cv = streams.get(cmd, (np.zeros(0, dtype=np.int64), np.zeros(0)))
        ht, hv = streams[held]
        reports = None if late is None else [r for r in late if r.get('topic') == cmd]
        checks.append(command_delivery_check(rel.rsplit('/', 1)[0], ct * 1e-9, cv,
                                             ht * 1e-9, hv, stalls=stalls,
                                             late_reports=reports))
    return checks


def _simulator_reports(bag_path: str | Path, namespace: str
                       ) -> tuple[list[tuple[float, float]] | None, list[dict] | None]:
    """From the simulator's events in the bag: (sim time s, wall gap ms) of each
    ``pacing_stall`` and the detail of each ``late_command``; (None, None) without its
    events topic in the bag."""
    topic = _abs(namespace, 'events')
    texts = read_bag_strings(bag_path, [topic]).get(topic)
    if texts is None:
        return None, None
    stalls, late = [], []
    for text in texts[1]:
        try:
            d = json.loads(text)
            if d.get('kind') == 'pacing_stall':
                stalls.append((float(d['time_s']), float(d['detail']['wall_gap_ms'])))
            elif d.get('kind') == 'late_command':
                detail = d['detail']
                late.append({'topic': str(detail['topic']),
                             'transport_ms': float(detail['transport_ms']),
                             'queue_ms': float(detail['queue_ms'])})
        except (ValueError, TypeError, KeyError, AttributeError):
            continue                      # a broken record counts as nothing
    return stalls, late
