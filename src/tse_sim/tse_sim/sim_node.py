"""ROS 2 node ``extruder_sim``: the simulated ZSK-25 around :class:`tse_sim.plant.ExtruderPlant`.

A thin adapter: the plant core (plain Python, :mod:`tse_sim.plant`) does all the physics.

Time
    The node paces itself on **wall time** (a steady-clock timer): every tick it advances the
    plant by as many 0.1 s steps as ``real_time_factor`` x elapsed wall time asks for (at most
    ``_MAX_BURST`` per tick; the rest is dropped and shows as ``late_steps`` in diagnostics),
    and publishes the plant time on ``/clock`` (``rosgraph_msgs/Clock``) after every step.
    Other nodes run with ``use_sim_time``.  Sim time starts at 0 and is 0.1 s at the first
    sample.  Before every step the node takes every command waiting in its subscriptions
    (oldest first, the newest wins), so a command reaches the plant at the next step even
    while the simulator runs behind and its timer is ready on every wait of the executor.  ``start_paused: true`` holds the plant (it then republishes its last sample and
    the clock twice a second of wall time, so a launcher sees the topics); setting it to
    false, live, starts or resumes the run.

Topics (relative, node run in namespace ``/tse``)
    Published, ``std_msgs/Float64``, one message per plant step (10 Hz of sim time):
    ``die/melt_temperature``, ``die/melt_pressure``, ``zone_a/melt_temperature``,
    ``zone_a/melt_pressure``, ``zone_b/melt_pressure``, ``drive/screw_speed``,
    ``drive/torque``, ``feeder/feed_rate``, ``barrel/zone1/temperature`` ..
    ``barrel/zone5/temperature`` (a sensor ``dropout`` fault skips the sample, ``nan``
    publishes NaN).  ``drive/screw_speed/setpoint`` (rpm) and ``feeder/feed_rate/setpoint``
    (kg/h): the read-back of the set-points the drive and the feeder hold (after the
    rejection and clamping of bad commands), as a PLC or the feeder bridge reports them; the
    controllers start AUTO from them.  ``events`` (``std_msgs/String``): one JSON object
    ``{"time_s", "kind", "detail"}`` per plant event as it happens (injected events, their
    ends, drive trips, bad commands, resets), so a recorder keeps them in the bag; kind
    ``pacing_stall`` is the node's own: between two plant steps at least 0.5 s of sim time
    went by (``wall_gap_ms``, ``sim_behind_s``, the
    hypervisor's ``steal_ms`` across it; :mod:`tse_sim.pacing_stalls`), after which the plant
    caught up in a burst; kind ``late_command``: a command reached the plant at least 0.5 s of
    sim time after its publisher wrote it, split into ``transport_ms`` (write -> stored by the
    middleware here) and ``queue_ms`` (stored -> taken before a plant step;
    :mod:`tse_sim.command_latency`).
    Subscribed, ``std_msgs/Float64``: ``drive/screw_speed/command`` (rpm) and
    ``feeder/feed_rate/command`` (kg/h).  A NaN/inf command is ignored (the previous one is
    held), an out-of-range one is clamped (profile ranges); both are counted, logged once per
    episode (until a good command arrives) and reported in the ``events`` topic.

Material and lab (only when the profile has a ``material`` section; names from
:mod:`tse_bringup.lab_result`)
    Subscribed: ``feeder/blend/command`` (``std_msgs/Float64``, HDPE1 mass fraction 0-1,
    ``COMMAND_QOS``; same rules as the other commands, range [0, 1]).  Published:
    ``feeder/blend`` (fraction fed, with the 10 Hz measurements); ``quality/true_melt_index``
    (g/10 min) and ``quality/true_viscosity`` (Pa*s) at 1 Hz of sim time (the simulator's
    truth at the die, for scoring); ``quality/lab/result`` (``std_msgs/Float64MultiArray``,
    ``layout.dim[0].label`` = ``LAB_RESULT_LABEL``, ``data`` = ``LabResult.to_array()``,
    ``LATCHED_QOS``) and ``quality/lab/melt_index`` (``Float64``) when a lab result is ready:
    the simulated lab (:mod:`tse_sim.lab_samples`) fills a container over ``lab.container_s``
    every ``lab.interval_s`` and reports it ``lab.delay_s`` after the window.  Each container
    and each result is also an ``events`` record (kinds ``lab_sample``, ``lab_result``).

Services (``std_srvs/Trigger``)
    ``~/event/<kind>`` injects the event ``<kind>`` built from the current values of the
    parameters ``event.<kind>.<field>`` (table below); the response message is the event as
    JSON, or the reason it was refused.  ``~/event/clear`` ends every active event and fault.
    ``~/reset`` starts a new episode at the nominal point (time keeps running on ``/clock``:
    the plant's own clock restarts, the published sim time continues; the blend goes back to
    the profile's initial blend; containers in the lab keep their windows).
    ``~/lab/sample`` (with a material section) starts a lab container now; the response
    message is the sample as JSON (``sample_start_s``, ``sample_end_s``, ``ready_s``: the sim
    time its result is published, ``on_demand``).

    ================  =====================================================================
    kind              parameters (defaults)
    ================  =====================================================================
    polypropylene     ``magnitude`` 0.5 (PP mass fraction), ``duration_s`` 20.0
    bulk_density      ``factor`` 1.2 (delivered / set mass rate; 1.0 restores)
    die_blockage      ``pressure_jump_psi`` 100.0, ``duration_s`` 0.0 (0 = permanent)
    sensor_fault      ``channel_topic`` die/melt_pressure, ``mode`` stuck|nan|dropout|clear,
                      ``duration_s`` 0.0 (0 = until cleared)
    feeder_fault      ``mode`` stall|clear
    drive_fault       ``mode`` trip|clear
    ================  =====================================================================

Parameters
    ``profile`` (read-only): packaged profile name (``thesis_ch6``, ``thesis_ch7``) or YAML
    path; ``seed`` (read-only); ``noise`` (read-only): false switches every noise and
    disturbance source off; ``noise.wander``, ``noise.drift`` (read-only): false switches only
    the hour-scale wander or the heat-loss drift off (to tell kicks from slow disturbances);
    ``publish_rate_hz`` (read-only, 10 Hz = the plant step);
    ``real_time_factor`` (live, 1-200); ``start_paused`` (live); ``drive.speed_offset_rpm``
    (live, default from the profile's +1 rpm: the thesis's uncorrected one-way DAC offset);
    ``nice`` (read-only, -20-19, 0: every thread of the process at this nice value, the
    normal policy kept; below 0 needs CAP_SYS_NICE, else a warning);
    ``command_participant`` (read-only, false): true subscribes to the commands from a helper
    node ``extruder_sim_commands`` in a DDS participant of its own
    (:mod:`tse_sim.command_participant`), so they do not share a reception thread with the
    acknowledgements of the simulator's publications; it is never spun, the commands are taken
    before each step as above, and the simulator's links report its readers;
    the ``event.*`` parameters above (live); ``lab.interval_s`` (1800 s, 0 = on demand only),
    ``lab.delay_s`` (1200 s), ``lab.container_s`` (50 s), ``lab.repeatability_pct`` (+-3 %,
    a 2-sigma band), ``lab.viscosity_repeatability_pct`` (+-2 %), ``lab.seed`` (-1: derived
    from ``seed``), all read-only (the lab is built once, with its windows in flight).

Diagnostics (``/diagnostics``, 1 Hz wall): sim time, real-time factor set and achieved, late
steps, drive trip state, active faults, every plant counter, and with material the blend
(command and fed), the true melt index at the die and the lab samples pending.
"""
from __future__ import annotations

import json
import math
import sys
import time
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.parameter import Parameter
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from tse_bringup.qos import COMMAND_QOS, LATCHED_QOS, MEASUREMENT_PUB_QOS
from rclpy.time import Time
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, String
from std_srvs.srv import Trigger

from tse_bringup.base_node import DiagLevel, ParamFileError, ParamSpec, TseNode, nice_spec
from tse_bringup.event_categories import TIMING as EVENT_TIMING
from tse_bringup.lab_result import (BLEND_COMMAND_TOPIC, BLEND_TOPIC, LAB_MELT_INDEX_TOPIC,
                                    LAB_RESULT_FIELDS, LAB_RESULT_LABEL, LAB_RESULT_TOPIC,
                                    TRUE_MELT_INDEX_TOPIC, TRUE_VISCOSITY_TOPIC, LabResult)
from tse_bringup.node_main import run_node
from tse_sim.command_latency import CommandLatency
from tse_sim.command_participant import CommandParticipant
from tse_sim.events import EVENT_KINDS, SENSOR_FAULT_MODES, event_detail, event_from_dict
from tse_sim.lab_samples import LabSample, LabSampler
from tse_sim.pacing_stalls import StallWatch
from tse_sim.plant import Commands, ExtruderPlant, Measurements, measurement_topics
from tse_sim.profile import TOPICS, load_profile

__all__ = ['EVENT_PARAMS', 'SimNode', 'main']

NODE_NAME = 'extruder_sim'
_MAX_BURST = 20          # plant steps per timer tick at most
_MIN_TICK_S = 0.002      # shortest wall period of the pacing timer
_PAUSED_REPUBLISH_S = 0.5
_LAB_STREAM = 0x1AB      # mixed with the node seed into the lab's own seed (lab.seed = -1)

#: ``event.<kind>.<field>`` parameters: (field, default, description, unit, min, max, choices).
EVENT_PARAMS: dict[str, list[tuple[str, Any, str, str, float | None, float | None,
                                   tuple | None]]] = {
    'polypropylene': [
        ('magnitude', 0.5, 'PP mass fraction of the feed while added', '', 0.001, 1.0, None),
        ('duration_s', 20.0, 'how long PP is added', 's', 0.1, 3600.0, None)],
    'bulk_density': [
        ('factor', 1.2, 'delivered / set feed mass rate (1 restores)', '', 0.5, 1.5, None)],
    'die_blockage': [
        ('pressure_jump_psi', 100.0, 'die pressure jump (0 clears)', 'psi', 0.0, 5000.0, None),
        ('duration_s', 0.0, 'seconds until it clears (0 = permanent)', 's', 0.0, 36000.0,
         None)],
    'sensor_fault': [
        ('channel_topic', 'die/melt_pressure', 'measurement topic of the faulty sensor', '',
         None, None, TOPICS + ('*',)),
        ('mode', 'stuck', 'stuck, nan, dropout or clear', '', None, None, SENSOR_FAULT_MODES),
        ('duration_s', 0.0, 'seconds until it clears (0 = until cleared)', 's', 0.0, 36000.0,
         None)],
    'feeder_fault': [('mode', 'stall', 'stall or clear', '', None, None, ('stall', 'clear'))],
    'drive_fault': [('mode', 'trip', 'trip or clear', '', None, None, ('trip', 'clear'))],
}
assert set(EVENT_PARAMS) == set(EVENT_KINDS)


def _profile_reason(value: str) -> str | None:
    try:
        load_profile(value)
    except ValueError as exc:
        return str(exc)
    return None


def _param_specs() -> list[ParamSpec]:
    specs = [
        ParamSpec('profile', 'thesis_ch6', 'plant profile: packaged name or YAML path',
                  read_only=True, validator=_profile_reason),
        ParamSpec('seed', 0, 'seed of every noise source', '', 0, 2**31 - 1, read_only=True),
        ParamSpec('noise', True, 'noise and disturbances on (false: deterministic plant)',
                  read_only=True),
        ParamSpec('noise.wander', True, "the profile's hour-scale wander of T_m and P_m "
                  '(false: off, the other noise stays)', read_only=True),
        ParamSpec('noise.drift', True, "the profile's slow T_m heat-loss drift (false: off)",
                  read_only=True),
        ParamSpec('publish_rate_hz', 10.0, 'sample rate of the measurements = 1 / plant step '
                  '(sim time)', 'Hz', read_only=True, choices=(5.0, 10.0, 20.0)),
        ParamSpec('real_time_factor', 1.0, 'sim seconds per wall second', '', 1.0, 200.0),
        ParamSpec('start_paused', False, 'hold the plant (true) or run it (false)'),
        ParamSpec('drive.speed_offset_rpm', 1.0,
                  'actual screw speed minus commanded (one-way DAC path; default: the '
                  "profile's value)", 'rpm', -10.0, 10.0),
        nice_spec('the thread that steps the plant'),
        ParamSpec('command_participant', False, 'take the commands through a DDS participant '
                  'of their own (its own reception thread, apart from the acknowledgements '
                  "of the simulator's publications)", read_only=True),
    ]
    for kind, fields in EVENT_PARAMS.items():
        for name, default, text, unit, lo, hi, choices in fields:
            specs.append(ParamSpec(f'event.{kind}.{name}', default, f'{kind} event: {text}',
                                   unit, lo, hi, choices=choices))
    specs += [
        ParamSpec('lab.interval_s', 1800.0, 'time between scheduled lab containers (0: on '
                  'demand only, ~/lab/sample); with a material section only', 's', 0.0, 86400.0,
                  read_only=True),
        ParamSpec('lab.delay_s', 1200.0, 'time from the end of a container to its lab result',
                  's', 0.0, 86400.0, read_only=True),
        ParamSpec('lab.container_s', 50.0, 'time to fill one container at the die', 's',
                  0.1, 3600.0, read_only=True),
        ParamSpec('lab.repeatability_pct', 3.0, 'melt-index repeatability, +- as a 2-sigma '
                  'band (sigma = half)', '%', 0.0, 50.0, read_only=True),
        ParamSpec('lab.viscosity_repeatability_pct', 2.0, 'viscosity repeatability, +- as a '
                  '2-sigma band (assumption)', '%', 0.0, 50.0, read_only=True),
        ParamSpec('lab.seed', -1, "seed of the lab's errors (-1: derived from seed)", '',
                  -1, 2**31 - 1, read_only=True),
    ]
    return specs


def _lab_reason(p: dict[str, Any]) -> str | None:
    if 0.0 < p['lab.interval_s'] < p['lab.container_s']:
        return (f"lab.interval_s={p['lab.interval_s']} must be 0 (on demand only) or >= "
                f"lab.container_s={p['lab.container_s']}")
    return None


class SimNode(TseNode):
    """The ``extruder_sim`` node (see the module docstring for its interface)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, param_specs=_param_specs(), **kwargs)
        p = self.params
        reason = _lab_reason(p)
        if reason:
            raise ParamFileError(reason)
        overrides = {f'noise.{k}.enabled': False for k in ('wander', 'drift')
                     if not p[f'noise.{k}']}
        profile = load_profile(p['profile'], overrides=overrides)
        self.plant = ExtruderPlant(profile, seed=p['seed'], dt_s=1.0 / p['publish_rate_hz'],
                                   noise=p['noise'])
        self._dt = self.plant.dt_s
        self._paused = bool(p['start_paused'])
        self._sim_offset = 0.0           # published sim time = plant time + offset (resets)
        self._events_seen = 0
        self._new_speed: float | None = None
        self._new_feed: float | None = None
        self._late_steps = 0
        self._published = 0  # measurement samples (not paused repeats): zero-loss checks
        self._last: dict[str, float | None] = {}
        # Deep reliable history: the recorder must get every sample at 50-100x (tse_bringup.qos)
        self._pubs = {t: self.create_publisher(Float64, t, MEASUREMENT_PUB_QOS) for t in TOPICS}
        self._clock_pub = self.create_publisher(ClockMsg, '/clock', MEASUREMENT_PUB_QOS)
        self._setpoint_pubs = (
            self.create_publisher(Float64, 'drive/screw_speed/setpoint', MEASUREMENT_PUB_QOS),
            self.create_publisher(Float64, 'feeder/feed_rate/setpoint', MEASUREMENT_PUB_QOS))
        self._events_pub = self.create_publisher(String, 'events', QoSProfile(
            depth=1000, reliability=QoSReliabilityPolicy.RELIABLE,
            durability=QoSDurabilityPolicy.TRANSIENT_LOCAL))
        self._command_participant = (
            CommandParticipant(f'{NODE_NAME}_commands', self.get_namespace(),
                               self.context.get_domain_id())
            if p['command_participant'] else None)
        self._command_subs = [
            self._command_subscription('drive/screw_speed/command', self._on_speed),
            self._command_subscription('feeder/feed_rate/command', self._on_feed)]
        for kind in EVENT_KINDS:
            self.create_service(Trigger, f'~/event/{kind}',
                                lambda req, res, kind=kind: self._on_event(kind, res))
        self.create_service(Trigger, '~/event/clear', self._on_clear)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self._setup_material(p)
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = None
        self._spinning = False
        self._anchor()
        self._rtf_wall = time.monotonic()
        self._rtf_sim = self.sim_time_s
        self._rtf_achieved = 0.0
        self._last_paused_pub = -math.inf
        self._stalls = StallWatch()
        self._command_latency = CommandLatency()
        # The offset parameter defaults to the profile's value; an explicit one wins.  The
        # plant is reset after, so that it starts at steady state with that offset.
        offset = p['drive.speed_offset_rpm']
        if 'drive.speed_offset_rpm' in (getattr(self, '_parameter_overrides', {}) or {}):
            if offset != profile.drive.speed_offset_rpm:
                self.plant.set_speed_offset(offset)
        elif offset != profile.drive.speed_offset_rpm:
            result = self.set_parameters([Parameter(
                'drive.speed_offset_rpm', value=float(profile.drive.speed_offset_rpm))])[0]
            if not result.successful:
                raise ValueError(f'profile {profile.name}: drive.speed_offset_rpm: '
                                 f'{result.reason}')
        self._publish_sample(self.plant.reset())
        self._make_timer()
        self.apply_nice()
        self.get_logger().info(
            f'profile {profile.name}, seed {p["seed"]}, noise {p["noise"]}, '
            f'x{p["real_time_factor"]:g} real time{" (paused)" if self._paused else ""}')

    def _setup_material(self, p: dict[str, Any]) -> None:
        """Blend command, blend/truth/lab publishers, the lab and its service (material only)."""
        self._has_material = self.plant.material is not None
        self._new_blend: float | None = None
        self._last_truth_s = -math.inf     # sim second of the last truth publication
        self._last_lab_t: float | None = None
        self._lab_results = 0
        self.lab: LabSampler | None = None
        if not self._has_material:
            return
        self._blend_pub = self.create_publisher(Float64, BLEND_TOPIC, MEASUREMENT_PUB_QOS)
        self._true_mi_pub = self.create_publisher(Float64, TRUE_MELT_INDEX_TOPIC,
                                                  MEASUREMENT_PUB_QOS)
        self._true_eta_pub = self.create_publisher(Float64, TRUE_VISCOSITY_TOPIC,
                                                   MEASUREMENT_PUB_QOS)
        self._lab_pub = self.create_publisher(Float64MultiArray, LAB_RESULT_TOPIC, LATCHED_QOS)
        self._lab_mi_pub = self.create_publisher(Float64, LAB_MELT_INDEX_TOPIC, LATCHED_QOS)
        self._command_subs.append(self._command_subscription(BLEND_COMMAND_TOPIC,
                                                             self._on_blend))
        seed = p['lab.seed'] if p['lab.seed'] >= 0 else [p['seed'], _LAB_STREAM]
        self.lab = LabSampler(p['lab.interval_s'], p['lab.delay_s'], p['lab.container_s'],
                              p['lab.repeatability_pct'], p['lab.viscosity_repeatability_pct'],
                              rng=np.random.default_rng(seed))
        self.create_service(Trigger, '~/lab/sample', self._on_lab_sample)

    def _command_subscription(self, topic: str, callback: Any) -> Any:
        """A ``COMMAND_QOS`` subscription on ``topic`` (as this node resolves it), on this
        node or on the node of the command participant (never spun: taken before each step)."""
        if self._command_participant is None:
            return self.create_subscription(Float64, topic, callback, COMMAND_QOS)
        return self._command_participant.node.create_subscription(
            Float64, self.resolve_topic_name(topic), callback, COMMAND_QOS)

    def helper_subscriptions(self) -> tuple:
        return (() if self._command_participant is None
                else tuple(self._command_participant.node.subscriptions))

    # -- time -------------------------------------------------------------------------------
    @property
    def sim_time_s(self) -> float:
        """The published sim time, s."""
        return self._sim_offset + self.plant.time_s

    def _anchor(self) -> None:
        self._wall0 = time.monotonic()
        self._sim0 = self.plant.time_s

    def _make_timer(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
        self._tick_period_s = max(self._dt / self.params['real_time_factor'], _MIN_TICK_S)
        self._timer = self.create_timer(self._tick_period_s, self._tick, clock=self._wall)
        self._stalls.reset()

    def _tick(self) -> None:
        now = time.monotonic()
        if not self._spinning:     # first tick: start pacing now, not at construction
            self._spinning = True
            self._anchor()
            return
        if self._paused:
            self._stalls.reset()
            if now - self._last_paused_pub >= _PAUSED_REPUBLISH_S:
                self._last_paused_pub = now
                self._republish()
            return
        self._stalls.tick_started(now)
        target = self._sim0 + self.params['real_time_factor'] * (now - self._wall0)
        due = int((target - self.plant.time_s) / self._dt + 1e-6)
        if due > _MAX_BURST:
            self._late_steps += due - _MAX_BURST
            due = _MAX_BURST
            # Re-anchor: the dropped steps are not caught up later.
            self._wall0 = now
            self._sim0 = self.plant.time_s + due * self._dt
        for _ in range(due):
            self._step()
        self._stalls.tick_done(time.monotonic())

    def _take_commands(self) -> int:
        """Take every command waiting in the subscriptions' queues, oldest first; how many.

        The executor takes one message per subscription and wait, and the pacing timer is
        ready on every wait once the simulator runs behind: commands then queued up and
        reached the plant ever later (at x50 under load the held speed lagged the command
        stream by over 13 s of sim time). Taking them before every plant step bounds the
        delivery delay by one step plus the transport.
        """
        n = 0
        for sub in self._command_subs:
            while True:
                try:
                    with sub.handle:
                        got = sub.handle.take_message(sub.msg_type, sub.raw)
                except InvalidHandle:       # destroyed while shutting down
                    got = None
                if got is None:
                    break
                info = got[1]                  # rmw message info: the two stamps
                late = self._command_latency.take(
                    sub.topic_name, info.get('source_timestamp'),
                    info.get('received_timestamp'), time.time_ns(),
                    self.params['real_time_factor'])
                if late is not None:     # in the bag: transport or the simulator's own queue
                    self._node_event('late_command', late.to_dict(), EVENT_TIMING)
                sub.callback(got[0])
                n += 1
        return n

    def _step(self) -> None:
        stall = self._stalls.step(time.monotonic(), self.params['real_time_factor'],
                                  self._tick_period_s)
        if stall is not None:         # in the bag with the plant's events: where time went
            self._node_event('pacing_stall', stall.to_dict(), EVENT_TIMING)
        self._take_commands()
        cmd = None
        if (self._new_speed is not None or self._new_feed is not None
                or self._new_blend is not None):
            held = self.plant.held_commands
            cmd = Commands(held.screw_speed_rpm if self._new_speed is None else self._new_speed,
                           held.feed_rate_kg_h if self._new_feed is None else self._new_feed,
                           self._new_blend)       # None: the held blend is kept
            self._new_speed = self._new_feed = self._new_blend = None
        self._publish_sample(self.plant.step(cmd))

    # -- publishing -------------------------------------------------------------------------
    def _publish_sample(self, m: Measurements) -> None:
        self._publish_clock()
        values = measurement_topics(m)
        self._last = values
        for topic, value in values.items():
            if value is not None:
                self._pubs[topic].publish(Float64(data=float(value)))
                self._published += 1
        self._publish_setpoints()
        if self._has_material:
            self._publish_material(m)
        self._publish_events()

    def _publish_material(self, m: Measurements) -> None:
        """Blend (10 Hz), truth (1 Hz of sim time), and the lab: step it, publish results."""
        t = self.sim_time_s
        if m.blend_fraction is not None:
            self._blend_pub.publish(Float64(data=float(m.blend_fraction)))
        second = math.floor(t + 1e-6)
        if second > self._last_truth_s and m.melt_index_g_10min is not None:
            self._last_truth_s = second
            self._true_mi_pub.publish(Float64(data=float(m.melt_index_g_10min)))
            self._true_eta_pub.publish(Float64(data=float(m.viscosity_pa_s)))
        lab = self.lab
        assert lab is not None
        if self._last_lab_t is None or t > self._last_lab_t + 1e-9:  # a reset repeats t
            self._last_lab_t = t
            for sample in lab.step(t, m.melt_index_g_10min, m.viscosity_pa_s):
                self._node_event('lab_sample', sample.to_dict())
        for result in lab.pop_ready(t):
            self._publish_lab_result(result)

    def _publish_lab_result(self, result: LabResult) -> None:
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=LAB_RESULT_LABEL,
                                              size=len(LAB_RESULT_FIELDS),
                                              stride=len(LAB_RESULT_FIELDS))]
        msg.data = result.to_array()
        self._lab_pub.publish(msg)
        self._lab_mi_pub.publish(Float64(data=float(result.melt_index_g_10min)))
        self._lab_results += 1
        self._node_event('lab_result', dict(zip(LAB_RESULT_FIELDS, result.to_array())))
        self.get_logger().info(
            f'lab result: MI {result.melt_index_g_10min:.3f} g/10 min, viscosity '
            f'{result.viscosity_pa_s:.0f} Pa*s, sample {result.sample_start_s:.1f}-'
            f'{result.sample_end_s:.1f} s')

    def _node_event(self, kind: str, detail: dict[str, Any], category: str | None = None
                    ) -> None:
        """Publish a record of the node itself (lab, timing) on ``events``, like the plant's.

        ``category`` :data:`tse_bringup.event_categories.TIMING` marks the simulator's
        reports on its own pacing and command delivery: thousands an hour under overload, for
        the run checks and the bag, which an operator station counts instead of listing
        (:mod:`tse_hmi.hmi_node`).
        """
        d = {'time_s': round(self.sim_time_s, 9), 'kind': kind, 'detail': detail}
        if category is not None:
            d['category'] = category
        self._events_pub.publish(String(data=json.dumps(d, default=str)))

    def _publish_setpoints(self) -> None:
        held = self.plant.held_commands
        for pub, value in zip(self._setpoint_pubs, (held.screw_speed_rpm, held.feed_rate_kg_h)):
            pub.publish(Float64(data=float(value)))

    def _republish(self) -> None:
        self._publish_clock()
        for topic, value in self._last.items():
            if value is not None:
                self._pubs[topic].publish(Float64(data=float(value)))
        self._publish_setpoints()
        if self._has_material:
            w = self.plant.blend_at_feed
            if w is not None:
                self._blend_pub.publish(Float64(data=float(w)))

    def _publish_clock(self) -> None:
        ns = int(round(self.sim_time_s * 1e9))
        self._clock_pub.publish(ClockMsg(clock=Time(nanoseconds=ns).to_msg()))

    def _publish_events(self) -> None:
        plant = self.plant
        if plant.events_count < self._events_seen:     # the plant was reset
            self._events_seen = 0
        if plant.events_count == self._events_seen:
            return
        for rec in plant.events_since(self._events_seen):
            d = rec.to_dict()
            d['time_s'] = round(rec.time_s + self._sim_offset, 9)
            self._events_pub.publish(String(data=json.dumps(d, default=str)))
            if rec.kind == 'drive_trip':
                self.get_logger().error(f'drive tripped: {rec.detail}')
        self._events_seen = plant.events_count

    # -- inputs -----------------------------------------------------------------------------
    def _on_speed(self, msg: Float64) -> None:
        self._new_speed = msg.data
        self._check_command('screw speed', msg.data, self.plant.profile.drive.speed_range_rpm,
                            'rpm')

    def _on_feed(self, msg: Float64) -> None:
        self._new_feed = msg.data
        self._check_command('feed rate', msg.data, self.plant.profile.feeder.feed_range_kg_h,
                            'kg/h')

    def _on_blend(self, msg: Float64) -> None:
        self._new_blend = msg.data
        self._check_command('blend', msg.data, (0.0, 1.0), '(HDPE1 mass fraction)')

    def _on_lab_sample(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        assert self.lab is not None
        try:
            sample: LabSample = self.lab.request(self.sim_time_s)
        except (RuntimeError, ValueError) as exc:
            res.success = False
            res.message = str(exc)
            return res
        self._node_event('lab_sample', sample.to_dict())
        res.success = True
        res.message = json.dumps(sample.to_dict())
        self.get_logger().info(f'lab sample {sample.start_s:.1f}-{sample.end_s:.1f} s, result '
                               f'at {sample.ready_s:.1f} s')
        return res

    def _check_command(self, what: str, value: float, limits: tuple[float, ...],
                       unit: str) -> None:
        """Log a bad command once per episode (until a good one); the plant counts each."""
        lo, hi = limits
        key = f'bad_command:{what}'
        if lo <= value <= hi:
            self.end_episode(key, f'{what} commands valid again')
        elif math.isfinite(value):
            self.log_once(key, f'{what} command {value} {unit} outside [{lo}, {hi}]: clamped')
        else:
            self.log_once(key, f'{what} command {value}: ignored, previous command held')

    def _event_params(self, kind: str) -> dict[str, Any]:
        return {name: self.params[f'event.{kind}.{name}'] for name, *_ in EVENT_PARAMS[kind]}

    def _on_event(self, kind: str, res: Trigger.Response) -> Trigger.Response:
        try:
            event = event_from_dict(kind, self._event_params(kind))
        except ValueError as exc:
            res.success = False
            res.message = str(exc)
            self.get_logger().warn(f'event {kind} refused: {exc}')
            return res
        self.plant.inject(event)
        self._publish_events()
        res.success = True
        res.message = json.dumps({'kind': kind, 'detail': event_detail(event),
                                  'time_s': self.sim_time_s})
        self.get_logger().info(f'event {kind} injected at t = {self.sim_time_s:.1f} s: '
                               f'{event_detail(event)}')
        return res

    def _on_clear(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        self.plant.clear_events()
        self._publish_events()
        res.success = True
        res.message = 'all events and faults cleared'
        return res

    def _on_reset(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        self._sim_offset += self.plant.time_s
        self._events_seen = 0
        self._publish_sample(self.plant.reset())
        self._anchor()
        res.success = True
        res.message = f'new episode at sim time {self.sim_time_s:.1f} s'
        return res

    # -- parameters and diagnostics ---------------------------------------------------------
    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        if 'drive.speed_offset_rpm' in changed:
            self.plant.set_speed_offset(changed['drive.speed_offset_rpm'])
            self._publish_events()
        if 'start_paused' in changed:
            self._paused = bool(changed['start_paused'])
            self._anchor()
            self.get_logger().info('paused' if self._paused else
                                   f'running at t = {self.sim_time_s:.1f} s')
        if 'real_time_factor' in changed:
            self._anchor()
            self._make_timer()

    def diagnostics(self) -> list:
        now = time.monotonic()
        sim = self.sim_time_s
        if now - self._rtf_wall > 0.2:
            self._rtf_achieved = (sim - self._rtf_sim) / (now - self._rtf_wall)
            self._rtf_wall, self._rtf_sim = now, sim
        rtf = self.params['real_time_factor']
        plant = self.plant
        level, message = DiagLevel.OK, f'running x{self._rtf_achieved:.1f}'
        if self._paused:
            message = 'paused'
        elif plant.drive_tripped:
            level, message = DiagLevel.WARN, 'drive tripped'
        elif self._rtf_achieved < 0.8 * rtf:
            level, message = DiagLevel.WARN, (f'behind: x{self._rtf_achieved:.1f} of '
                                              f'x{rtf:g}')
        values = {'profile': plant.profile.name, 'seed': plant.seed, 'sim_time_s': sim,
                  'real_time_factor': rtf, 'real_time_factor_achieved': self._rtf_achieved,
                  'late_steps': self._late_steps, 'paused': self._paused,
                  'pacing_stalls': self._stalls.stalls,
                  'largest_pacing_gap_ms': round(self._stalls.largest_gap_ms, 3),
                  'longest_tick_ms': round(self._stalls.longest_tick_ms, 3),
                  'late_commands': self._command_latency.late,
                  'command_transport_max_ms': round(self._command_latency.max_transport_ms, 3),
                  'command_queue_max_ms': round(self._command_latency.max_queue_ms, 3),
                  'steal_s': self._stalls.steal_since_start_s(),
                  'published_measurements': self._published,
                  'drive_tripped': plant.drive_tripped,
                  'speed_command_rpm': plant.held_commands.screw_speed_rpm,
                  'feed_command_kg_h': plant.held_commands.feed_rate_kg_h}
        if self.lab is not None:
            values.update({'blend_command': plant.held_commands.blend_fraction,
                           'blend_fraction': plant.blend_at_feed,
                           'blend_at_die': plant.blend_at_die,
                           'true_melt_index_g_10min': plant.true_melt_index,
                           'true_viscosity_pa_s': plant.true_viscosity_pa_s,
                           'lab_samples_pending': self.lab.pending,
                           'lab_samples_taken': self.lab.samples_taken,
                           'lab_results_published': self._lab_results})
        values.update(plant.counters)
        return [self.make_status(level, message, values)]

    def on_shutdown(self) -> None:
        text = (f'stopping at sim time {self.sim_time_s:.1f} s; published measurements '
                f'{self._published}; counters {self.plant.counters}')
        if self.context.ok():
            self.get_logger().info(text)
        else:  # after SIGINT the context is gone and /rosout with it
            print(f'[{NODE_NAME}] {text}', file=sys.stderr)

    def destroy_node(self) -> None:
        try:
            super().destroy_node()
        finally:
            participant = getattr(self, '_command_participant', None)
            if participant is not None:
                self._command_subs = []
                participant.destroy()


def main(args: list[str] | None = None) -> int:
    """Entry point ``sim_node``."""
    return run_node(SimNode, args)


if __name__ == '__main__':
    sys.exit(main())
