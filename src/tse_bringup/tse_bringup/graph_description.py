"""Graph descriptions: which node processes a start script brings up, with which parameters.

A description is a YAML file (shipped ones live in ``tse_bringup/graphs``)::

    graph: sim_open_loop
    description: Simulated extruder with the recorder.
    namespace: tse                     # default namespace of every node
    nodes:
      - name: extruder_sim             # ROS node name (discovery check, log prefix)
        module: tse_sim.sim_node       # started as ``python -m <module>``
        params_files: [tse_sim:config/sim.yaml]   # 'package:relative/path' or a path
        parameters: {real_time_factor: 10.0}      # inline overrides (highest priority)
        wait_for_topics: [die/melt_temperature]   # ready when each has delivered a message
        wait_for_subscriptions: [drive/screw_speed]   # ready when this node subscribes to each
        respawn: false                 # restart when it dies (else the graph stops)
        max_respawns: 3
        executor_args: []              # extra command-line arguments before --ros-args
        start_mode: manual             # controllers only: manual | auto (see below)
        publishes_clock: false         # default: true for the simulator modules

A controller node (a module of :data:`CONTROLLER_MODULES`, or any node that states
``start_mode``) has a start mode: the stated ``start_mode`` is checked against the node's
``start_auto`` parameter (params files, then ``parameters``; default false = manual), so the
description cannot claim one mode while the node starts in the other; where it is not stated
it is taken from ``start_auto`` (every shipped graph states it, see
test_shipped_descriptions). ``--set <node>.start_auto=...`` overrides move the start mode with
them. ``publishes_clock`` marks the nodes that publish sim
time on ``/clock`` (the launcher refuses to start a second publisher onto a clock topic).

``GraphDescription.load`` validates every key and names the offending one in its error.
"""
from __future__ import annotations

import importlib.resources
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

__all__ = ['GraphError', 'NodeLaunch', 'GraphDescription', 'resolve_resource', 'shipped_graphs',
           'CONTROLLER_MODULES', 'CLOCK_MODULES', 'DEFAULT_NAMESPACE', 'START_MODES',
           'enable_command']

DEFAULT_NAMESPACE = '/tse'
START_MODES = ('manual', 'auto')
# Nodes with a read-only ``start_auto`` parameter (default false) and a ``~/enable`` service
# (std_srvs/SetBool); test_shipped_descriptions checks the list against the modules.
CONTROLLER_MODULES = frozenset({'tse_mpc.mpc_node', 'tse_mpc.pi_node', 'tse_mpc.npi_node',
                                'tse_mpc.nmpc_node', 'tse_mpc.quality_controller_node'})
# Nodes that publish sim time on /clock.
CLOCK_MODULES = frozenset({'tse_sim.sim_node', 'tse_sim.virtual_devices_node'})

_NAME_RE = re.compile(r'^[A-Za-z][A-Za-z0-9_]*$')
_NS_RE = re.compile(r'^/?([A-Za-z][A-Za-z0-9_]*)(/[A-Za-z][A-Za-z0-9_]*)*$')


class GraphError(ValueError):
    """A graph description is malformed; the message names the key."""


def resolve_resource(ref: str, base_dir: Path | None = None) -> Path:
    """Resolve ``'package:relative/path'`` through importlib.resources, else a file path."""
    if ':' in ref and not ref.startswith('/') and not re.match(r'^[A-Za-z]:\\', ref):
        pkg, rel = ref.split(':', 1)
        try:
            path = Path(str(importlib.resources.files(pkg) / rel))
        except ModuleNotFoundError as exc:
            raise GraphError(f'resource {ref!r}: package {pkg!r} is not installed') from exc
    else:
        path = Path(ref)
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
    if not path.is_file():
        raise GraphError(f'resource {ref!r} not found (looked at {path})')
    return path


def validate_namespace(namespace: str) -> str:
    """Return ``namespace`` as an absolute ROS namespace, or raise GraphError."""
    ns = namespace.strip()
    if ns in ('', '/'):
        return '/'
    if not _NS_RE.match(ns):
        raise GraphError(f'namespace {namespace!r} is not a valid ROS namespace')
    return '/' + ns.strip('/')


@dataclass(frozen=True)
class NodeLaunch:
    """One node process of a graph."""

    name: str
    module: str
    params_files: tuple[Path, ...] = ()
    parameters: dict[str, Any] = field(default_factory=dict)
    wait_for_topics: tuple[str, ...] = ()
    wait_for_subscriptions: tuple[str, ...] = ()
    respawn: bool = False
    max_respawns: int = 3
    namespace: str | None = None
    extra_args: tuple[str, ...] = ()
    start_mode: str | None = None
    publishes_clock: bool = False

    def __post_init__(self) -> None:
        if not _NAME_RE.match(self.name):
            raise GraphError(f'nodes[].name {self.name!r} is not a valid ROS node name')
        if not re.match(r'^[A-Za-z_][\w.]*$', self.module):
            raise GraphError(f'node {self.name}: module {self.module!r} is not a module path')
        if self.max_respawns < 0:
            raise GraphError(f'node {self.name}: max_respawns must be >= 0')
        if self.start_mode is not None and self.start_mode not in START_MODES:
            raise GraphError(f'node {self.name}: start_mode {self.start_mode!r} must be one of '
                             f'{list(START_MODES)}')

    def effective_parameters(self) -> dict[str, Any]:
        """The parameters the node starts with beside its defaults: its params files in
        order, then the inline ``parameters`` (as ``--ros-args`` applies them)."""
        values: dict[str, Any] = {}
        for f in self.params_files:
            values.update(_params_file_values(f, self.name))
        values.update(self.parameters)
        return values

    @property
    def is_controller(self) -> bool:
        """Whether the node is a controller with a start mode and ``~/enable``."""
        return self.start_mode is not None


def _params_file_values(path: Path, node_name: str) -> dict[str, Any]:
    """Parameters a ROS params file gives ``node_name`` (``/**``, name or ``.../name`` keys)."""
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise GraphError(f'params file {path}: invalid YAML: {exc}') from exc
    values: dict[str, Any] = {}
    if not isinstance(data, dict):
        return values
    for key, body in data.items():
        key = str(key)
        if key in ('/**', '**') or key.lstrip('/') == node_name or key.endswith('/' + node_name):
            if isinstance(body, dict) and isinstance(body.get('ros__parameters'), dict):
                values.update(body['ros__parameters'])
    return values


def _effective_start_auto(launch: NodeLaunch) -> Any:
    """``start_auto`` as the node will see it: params files, then inline parameters."""
    value: Any = False
    for f in launch.params_files:
        value = _params_file_values(f, launch.name).get('start_auto', value)
    return launch.parameters.get('start_auto', value)


def _checked_start_mode(launch: NodeLaunch, stated: Any) -> str | None:
    """The validated start mode of a node (None for a non-controller), or GraphError."""
    if stated is None and launch.module not in CONTROLLER_MODULES:
        return None
    start_auto = _effective_start_auto(launch)
    if not isinstance(start_auto, bool):
        raise GraphError(f'node {launch.name}: start_auto must be true or false, got '
                         f'{start_auto!r}')
    actual = 'auto' if start_auto else 'manual'
    if stated is not None and stated != actual:
        raise GraphError(f'node {launch.name}: start_mode {stated} disagrees with its '
                         f'start_auto {str(start_auto).lower()} (start_mode {actual})')
    return actual


def enable_command(namespace: str, node: str, auto: bool = True,
                   domain_id: int | None = None) -> str:
    """The ``ros2 service call`` that switches controller ``node`` to AUTO (or MANUAL).

    ``domain_id`` prefixes ``ROS_DOMAIN_ID=<id>`` (when the caller's shell may differ).
    """
    service = f"{namespace.rstrip('/')}/{node}/enable"
    prefix = '' if domain_id is None else f'ROS_DOMAIN_ID={domain_id} '
    data = 'true' if auto else 'false'
    return f'{prefix}ros2 service call {service} std_srvs/srv/SetBool "{{data: {data}}}"'


_NODE_KEYS = {'name', 'module', 'params_files', 'parameters', 'wait_for_topics',
              'wait_for_subscriptions', 'respawn', 'max_respawns', 'namespace', 'extra_args',
              'start_mode', 'publishes_clock'}
_GRAPH_KEYS = {'graph', 'description', 'namespace', 'nodes'}


@dataclass(frozen=True)
class GraphDescription:
    """A validated graph: name, default namespace and node launches."""

    name: str
    description: str
    namespace: str
    nodes: tuple[NodeLaunch, ...]
    source: Path | None = None

    @classmethod
    def load(cls, ref: str | Path) -> GraphDescription:
        """Load a shipped graph by name (``sim_open_loop``) or a YAML file by path."""
        path = Path(ref)
        if not path.suffix:
            shipped = shipped_graphs()
            if str(ref) not in shipped:
                raise GraphError(f'unknown graph {ref!r}; shipped graphs: {sorted(shipped)}')
            path = shipped[str(ref)]
        try:
            data = yaml.safe_load(path.read_text())
        except FileNotFoundError as exc:
            raise GraphError(f'graph file {path} not found') from exc
        except yaml.YAMLError as exc:
            raise GraphError(f'graph file {path}: invalid YAML: {exc}') from exc
        return cls.from_dict(data, base_dir=path.parent, source=path)

    @classmethod
    def from_dict(cls, data: Any, base_dir: Path | None = None,
                  source: Path | None = None) -> GraphDescription:
        """Validate a parsed description."""
        if not isinstance(data, dict):
            raise GraphError('graph description must be a mapping')
        unknown = set(data) - _GRAPH_KEYS
        if unknown:
            raise GraphError(f'unknown key(s) {sorted(unknown)}; allowed: {sorted(_GRAPH_KEYS)}')
        for key in ('graph', 'nodes'):
            if key not in data:
                raise GraphError(f'missing key {key!r}')
        nodes_raw = data['nodes']
        if not isinstance(nodes_raw, list) or not nodes_raw:
            raise GraphError("'nodes' must be a non-empty list")
        nodes = []
        for i, raw in enumerate(nodes_raw):
            where = f'nodes[{i}]'
            if not isinstance(raw, dict):
                raise GraphError(f'{where} must be a mapping')
            unknown = set(raw) - _NODE_KEYS
            if unknown:
                raise GraphError(f'{where}: unknown key(s) {sorted(unknown)}')
            for key in ('name', 'module'):
                if key not in raw:
                    raise GraphError(f'{where}: missing key {key!r}')
            params = raw.get('parameters') or {}
            if not isinstance(params, dict):
                raise GraphError(f'{where}.parameters must be a mapping')
            files = tuple(resolve_resource(str(f), base_dir) for f in raw.get('params_files') or [])
            ns = raw.get('namespace')
            module = str(raw['module'])
            launch = NodeLaunch(
                name=str(raw['name']), module=module, params_files=files,
                parameters=dict(params),
                wait_for_topics=tuple(str(t) for t in raw.get('wait_for_topics') or []),
                wait_for_subscriptions=tuple(
                    str(t) for t in raw.get('wait_for_subscriptions') or []),
                respawn=bool(raw.get('respawn', False)),
                max_respawns=int(raw.get('max_respawns', 3)),
                namespace=None if ns is None else validate_namespace(str(ns)),
                extra_args=tuple(str(a) for a in raw.get('extra_args') or []),
                start_mode=raw.get('start_mode'),
                publishes_clock=bool(raw.get('publishes_clock', module in CLOCK_MODULES)))
            nodes.append(replace(launch, start_mode=_checked_start_mode(
                launch, raw.get('start_mode'))))
        names = [n.name for n in nodes]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise GraphError(f'duplicate node name(s) {sorted(dup)}')
        return cls(name=str(data['graph']), description=str(data.get('description', '')),
                   namespace=validate_namespace(str(data.get('namespace', 'tse'))),
                   nodes=tuple(nodes), source=source)

    def with_overrides(self, overrides: dict[str, dict[str, Any]] | None = None,
                       namespace: str | None = None,
                       without: tuple[str, ...] = ()) -> GraphDescription:
        """A copy with per-node parameter overrides, another namespace, nodes removed."""
        overrides = overrides or {}
        unknown = set(overrides) - {n.name for n in self.nodes}
        if unknown:
            raise GraphError(f'overrides for unknown node(s) {sorted(unknown)}')
        nodes = tuple(_overridden(n, overrides.get(n.name, {}))
                      for n in self.nodes if n.name not in without)
        ns = self.namespace if namespace is None else validate_namespace(namespace)
        return replace(self, nodes=nodes, namespace=ns)

    @property
    def controllers(self) -> tuple[NodeLaunch, ...]:
        """The controller nodes (those with a start mode), in graph order."""
        return tuple(n for n in self.nodes if n.is_controller)

    @property
    def publishes_clock(self) -> bool:
        """Whether a node of the graph publishes sim time (``/clock``)."""
        return any(n.publishes_clock for n in self.nodes)


def _overridden(launch: NodeLaunch, params: dict[str, Any]) -> NodeLaunch:
    """``launch`` with parameter overrides; a ``start_auto`` override moves its start mode."""
    out = replace(launch, parameters={**launch.parameters, **params})
    if out.is_controller and 'start_auto' in params:
        value = params['start_auto']
        if not isinstance(value, bool):
            raise GraphError(f'{launch.name}.start_auto must be true or false, got {value!r}')
        out = replace(out, start_mode='auto' if value else 'manual')
    return out


def shipped_graphs() -> dict[str, Path]:
    """Graph name -> YAML path of every graph shipped in ``tse_bringup/graphs``."""
    root = Path(str(importlib.resources.files('tse_bringup') / 'graphs'))
    return {p.stem: p for p in sorted(root.glob('*.yaml'))}
