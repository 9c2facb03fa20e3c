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

``GraphDescription.load`` validates every key and names the offending one in its error.
"""
from __future__ import annotations

import importlib.resources
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

__all__ = ['GraphError', 'NodeLaunch', 'GraphDescription', 'resolve_resource', 'shipped_graphs']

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

    def __post_init__(self) -> None:
        if not _NAME_RE.match(self.name):
            raise GraphError(f'nodes[].name {self.name!r} is not a valid ROS node name')
        if not re.match(r'^[A-Za-z_][\w.]*$', self.module):
            raise GraphError(f'node {self.name}: module {self.module!r} is not a module path')
        if self.max_respawns < 0:
            raise GraphError(f'node {self.name}: max_respawns must be >= 0')


_NODE_KEYS = {'name', 'module', 'params_files', 'parameters', 'wait_for_topics',
              'wait_for_subscriptions', 'respawn', 'max_respawns', 'namespace', 'extra_args'}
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
            nodes.append(NodeLaunch(
                name=str(raw['name']), module=str(raw['module']), params_files=files,
                parameters=dict(params),
                wait_for_topics=tuple(str(t) for t in raw.get('wait_for_topics') or []),
                wait_for_subscriptions=tuple(
                    str(t) for t in raw.get('wait_for_subscriptions') or []),
                respawn=bool(raw.get('respawn', False)),
                max_respawns=int(raw.get('max_respawns', 3)),
                namespace=None if ns is None else validate_namespace(str(ns)),
                extra_args=tuple(str(a) for a in raw.get('extra_args') or [])))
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
        nodes = tuple(
            replace(n, parameters={**n.parameters, **overrides.get(n.name, {})})
            for n in self.nodes if n.name not in without)
        ns = self.namespace if namespace is None else validate_namespace(namespace)
        return replace(self, nodes=nodes, namespace=ns)


def shipped_graphs() -> dict[str, Path]:
    """Graph name -> YAML path of every graph shipped in ``tse_bringup/graphs``."""
    root = Path(str(importlib.resources.files('tse_bringup') / 'graphs'))
    return {p.stem: p for p in sorted(root.glob('*.yaml'))}
