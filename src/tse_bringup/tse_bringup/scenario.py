"""Scenario descriptions: a graph, a duration in sim time and timed operator actions.

A scenario YAML (shipped ones live in ``<package>/scenarios/``)::

    scenario: tm_step
    description: T_m set-point 211 -> 212 degC after 2 min (thesis Fig. 6.6).
    graph: closed_loop_{controller}     # {controller} is replaced by --controller
    controller: mpc                     # default controller
    duration_s: 900.0                   # sim seconds
    real_time_factor: 50.0
    overrides: {extruder_sim: {seed: 0}}
    actions:                            # at sim time t (s), in order
      - {t: 0.0, call: {service: '{controller}/enable', type: SetBool, data: true}}
      - {t: 120.0, set: {node: '{controller}', param: setpoint.melt_temperature, value: 212.0}}
      - {t: 60.0, publish: {topic: drive/screw_speed/command, value: 150.0}}
    report: tse_mpc.closed_loop_report:closed_loop_report   # module:function(run) -> metrics

Service names and topics are relative to the graph namespace. ``report`` names a function
that takes a :class:`tse_bringup.scenario_runner.ScenarioRun` and returns a JSON-able metrics
dict (and may write figures into the run directory).
"""
from __future__ import annotations

import importlib
import importlib.resources
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

__all__ = ['ScenarioError', 'Action', 'Scenario', 'shipped_scenarios', 'SCENARIO_PACKAGES']

SCENARIO_PACKAGES = ('tse_bringup', 'tse_mpc', 'tse_ident', 'tse_drivers', 'tse_sim')
_ACTION_KINDS = ('call', 'set', 'publish')
_KEYS = {'scenario', 'description', 'graph', 'controller', 'controllers', 'duration_s',
         'real_time_factor', 'overrides', 'actions', 'report', 'ready_timeout_s'}


class ScenarioError(ValueError):
    """A scenario file is malformed; the message names the key."""


@dataclass(frozen=True)
class Action:
    """One timed operator action."""

    t_s: float
    kind: str
    spec: dict[str, Any]

    def describe(self) -> str:
        s = self.spec
        if self.kind == 'call':
            return f"call {s['service']}" + (f" data={s['data']}" if 'data' in s else '')
        if self.kind == 'set':
            return f"set {s['node']}.{s['param']}={s['value']}"
        return f"publish {s['topic']}={s['value']}"


@dataclass(frozen=True)
class Scenario:
    """A validated scenario with ``{controller}`` substituted."""

    name: str
    description: str
    graph: str
    controller: str
    duration_s: float
    real_time_factor: float
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    actions: tuple[Action, ...] = ()
    report: str | None = None
    ready_timeout_s: float = 60.0
    controllers: tuple[str, ...] = ()

    @classmethod
    def load(cls, ref: str | Path, controller: str | None = None) -> Scenario:
        path = Path(ref)
        if not path.suffix:
            shipped = shipped_scenarios()
            if str(ref) not in shipped:
                raise ScenarioError(
                    f'unknown scenario {ref!r}; shipped: {sorted(shipped)}')
            path = shipped[str(ref)]
        try:
            data = yaml.safe_load(path.read_text())
        except FileNotFoundError as exc:
            raise ScenarioError(f'scenario file {path} not found') from exc
        except yaml.YAMLError as exc:
            raise ScenarioError(f'scenario file {path}: invalid YAML: {exc}') from exc
        return cls.from_dict(data, controller)

    @classmethod
    def from_dict(cls, data: Any, controller: str | None = None) -> Scenario:
        if not isinstance(data, dict):
            raise ScenarioError('scenario must be a mapping')
        unknown = set(data) - _KEYS
        if unknown:
            raise ScenarioError(f'unknown key(s) {sorted(unknown)}; allowed {sorted(_KEYS)}')
        for key in ('scenario', 'graph', 'duration_s'):
            if key not in data:
                raise ScenarioError(f'missing key {key!r}')
        ctrl = controller or data.get('controller') or ''
        allowed = tuple(data.get('controllers') or ())
        if allowed and ctrl not in allowed:
            raise ScenarioError(f'controller {ctrl!r} not supported by scenario '
                                f"{data['scenario']}; choose one of {list(allowed)}")

        def sub(value: Any) -> Any:
            if isinstance(value, str):
                return value.replace('{controller}', ctrl)
            if isinstance(value, dict):
                return {sub(k): sub(v) for k, v in value.items()}
            if isinstance(value, list):
                return [sub(v) for v in value]
            return value

        data = sub(data)
        duration = float(data['duration_s'])
        if duration <= 0:
            raise ScenarioError('duration_s must be > 0')
        rtf = float(data.get('real_time_factor', 1.0))
        if not 1.0 <= rtf <= 200.0:
            raise ScenarioError('real_time_factor must be in [1, 200] (the simulator range)')
        actions = []
        for i, raw in enumerate(data.get('actions') or []):
            where = f'actions[{i}]'
            if not isinstance(raw, dict) or 't' not in raw:
                raise ScenarioError(f"{where}: needs 't' and one of {_ACTION_KINDS}")
            kinds = [k for k in _ACTION_KINDS if k in raw]
            if len(kinds) != 1 or set(raw) - {'t', *kinds}:
                raise ScenarioError(f'{where}: exactly one of {_ACTION_KINDS} besides t')
            kind = kinds[0]
            spec = raw[kind]
            need = {'call': ('service', 'type'), 'set': ('node', 'param', 'value'),
                    'publish': ('topic', 'value')}[kind]
            missing = [k for k in need if k not in (spec or {})]
            if missing:
                raise ScenarioError(f'{where}.{kind}: missing {missing}')
            if kind == 'call' and spec['type'] not in ('Trigger', 'SetBool'):
                raise ScenarioError(f'{where}.call.type must be Trigger or SetBool')
            t = float(raw['t'])
            if not 0 <= t <= duration:
                raise ScenarioError(f'{where}.t={t} outside [0, duration_s]')
            actions.append(Action(t, kind, dict(spec)))
        report = data.get('report')
        if report is not None and ':' not in str(report):
            raise ScenarioError("report must be 'module:function'")
        return cls(name=str(data['scenario']), description=str(data.get('description', '')),
                   graph=str(data['graph']), controller=ctrl, duration_s=duration,
                   real_time_factor=rtf, overrides=dict(data.get('overrides') or {}),
                   actions=tuple(sorted(actions, key=lambda a: a.t_s)),
                   report=None if report is None else str(report),
                   ready_timeout_s=float(data.get('ready_timeout_s', 60.0)),
                   controllers=allowed)

    def report_function(self):
        """Import the report function, or None."""
        if not self.report:
            return None
        module, func = self.report.split(':')
        try:
            return getattr(importlib.import_module(module), func)
        except (ImportError, AttributeError) as exc:
            raise ScenarioError(f'report {self.report!r} cannot be imported: {exc}') from exc


def shipped_scenarios() -> dict[str, Path]:
    """Scenario name -> file for every ``scenarios/*.yaml`` of the installed packages."""
    found: dict[str, Path] = {}
    for pkg in SCENARIO_PACKAGES:
        try:
            root = Path(str(importlib.resources.files(pkg) / 'scenarios'))
        except ModuleNotFoundError:
            continue
        for p in sorted(root.glob('*.yaml')):
            found.setdefault(p.stem, p)
    return found
