"""Start script core: bring a graph of node processes up, watch it, bring it down.

ROS 2 ``launch`` is not available with the PyPI wheels, so :class:`GraphLauncher` does its job
for our graphs: each node runs as its own process (``python -m <module> --ros-args ...
--params-file ...``), its output lines are prefixed with its name, readiness is checked over
DDS (every node discoverable, every ``wait_for_topics`` topic delivering), a dying node stops
the graph with its name and exit code (or is restarted when its description says
``respawn``), and shutdown is SIGINT, then SIGTERM, then SIGKILL per process group. Children
get ``PR_SET_PDEATHSIG`` so that even a ``kill -9`` of the launcher leaves no orphans.
"""
from __future__ import annotations

import collections
import ctypes
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

from tse_bringup.graph_description import GraphDescription, NodeLaunch
from tse_bringup.middleware import middleware_env

__all__ = ['GraphLauncher', 'NodeDied', 'GraphNotReady', 'NodeProcess']

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        libc = ctypes.CDLL('libc.so.6', use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


class NodeDied(RuntimeError):
    """A node process of the graph exited (and was not, or no longer, respawned)."""

    def __init__(self, name: str, returncode: int, tail: list[str]) -> None:
        self.name = name
        self.returncode = returncode
        self.tail = tail
        last = '\n'.join(tail[-15:])
        super().__init__(f'node {name} exited with code {returncode}\n{last}')


class GraphNotReady(RuntimeError):
    """The graph did not become ready within the timeout."""


@dataclass
class NodeProcess:
    """A running node process and what the launcher knows about it."""

    launch: NodeLaunch
    namespace: str
    popen: subprocess.Popen
    params_file: Path
    respawns: int = 0
    tail: collections.deque = field(default_factory=lambda: collections.deque(maxlen=200))
    reader: threading.Thread | None = None

    @property
    def pid(self) -> int:
        return self.popen.pid


class GraphLauncher:
    """Bring up and supervise the node processes of a :class:`GraphDescription`.

    Parameters
    ----------
    graph : GraphDescription
        What to start.
    domain_id : int, optional
        ``ROS_DOMAIN_ID`` of the graph (default: the environment's, else 0).
    use_sim_time : bool
        Passed to every node as the ``use_sim_time`` parameter.
    log_sink : text stream or callable, optional
        Where prefixed node output goes (default ``sys.stdout``); a callable gets each line.
    log_dir : Path, optional
        Also write each node's raw output to ``<log_dir>/<node>.log``.
    private_clock : bool
        Remap ``/clock`` to ``<namespace>/clock`` for every node, so that several simulated
        lines (each publishing its own sim time) run side by side in one domain.
    """

    def __init__(self, graph: GraphDescription, *, domain_id: int | None = None,
                 use_sim_time: bool = False,
                 log_sink: IO[str] | Callable[[str], None] | None = None,
                 log_dir: Path | None = None, private_clock: bool = False) -> None:
        self.graph = graph
        self.private_clock = private_clock
        if domain_id is None:
            domain_id = int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
        self.domain_id = domain_id
        self.env = middleware_env(domain_id=domain_id)
        self.use_sim_time = use_sim_time
        self._sink = log_sink if log_sink is not None else sys.stdout
        self._sink_lock = threading.Lock()
        self.log_dir = log_dir
        self._tmp = tempfile.TemporaryDirectory(prefix=f'tse_{graph.name}_')
        self.processes: dict[str, NodeProcess] = {}
        self._probe = None

    # -- process management ------------------------------------------------------------------
    def _command(self, launch: NodeLaunch, namespace: str, params_file: Path) -> list[str]:
        cmd = [sys.executable, '-u', '-m', launch.module, *launch.extra_args, '--ros-args',
               '-r', f'__node:={launch.name}', '-r', f'__ns:={namespace}']
        if self.private_clock:
            cmd += ['-r', f"/clock:={namespace.rstrip('/')}/clock"]
        for f in launch.params_files:
            cmd += ['--params-file', str(f)]
        cmd += ['--params-file', str(params_file)]
        return cmd

    def _write_params(self, launch: NodeLaunch) -> Path:
        params = {'use_sim_time': self.use_sim_time, **launch.parameters}
        path = Path(self._tmp.name) / f'{launch.name}.params.yaml'
        path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
        return path

    def _spawn(self, launch: NodeLaunch, previous: NodeProcess | None = None) -> NodeProcess:
        namespace = launch.namespace or self.graph.namespace
        params_file = self._write_params(launch)
        popen = subprocess.Popen(
            self._command(launch, namespace, params_file), env=self.env,
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            start_new_session=True, preexec_fn=_die_with_parent, text=True, bufsize=1)
        proc = NodeProcess(launch=launch, namespace=namespace, popen=popen,
                           params_file=params_file,
                           respawns=previous.respawns if previous else 0)
        if previous is not None:
            proc.tail = previous.tail
        proc.reader = threading.Thread(target=self._pump, args=(proc,), daemon=True)
        proc.reader.start()
        self.processes[launch.name] = proc
        return proc

    def _emit(self, line: str) -> None:
        with self._sink_lock:
            if callable(self._sink):
                self._sink(line)
            else:
                self._sink.write(line + '\n')
                self._sink.flush()

    def _pump(self, proc: NodeProcess) -> None:
        log = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log = open(self.log_dir / f'{proc.launch.name}.log', 'a', encoding='utf-8')
        try:
            assert proc.popen.stdout is not None
            for raw in proc.popen.stdout:
                line = raw.rstrip('\n')
                proc.tail.append(line)
                if log is not None:
                    log.write(line + '\n')
                    log.flush()
                self._emit(f'[{proc.launch.name}] {line}')
        finally:
            if log is not None:
                log.close()

    def start(self) -> None:
        """Start every node process (does not wait for readiness)."""
        for launch in self.graph.nodes:
            self._spawn(launch)

    def check(self) -> None:
        """Raise :class:`NodeDied` for a dead node, or respawn it when allowed."""
        for name, proc in list(self.processes.items()):
            code = proc.popen.poll()
            if code is None:
                continue
            if proc.reader is not None:
                proc.reader.join(timeout=2.0)
            if proc.launch.respawn and proc.respawns < proc.launch.max_respawns:
                proc.respawns += 1
                self._emit(f'[launcher] node {name} exited with code {code}; respawn '
                           f'{proc.respawns}/{proc.launch.max_respawns}')
                self._spawn(proc.launch, previous=proc)
                continue
            raise NodeDied(name, code, list(proc.tail))

    def pids(self) -> dict[str, int]:
        """Node name -> pid of its current process."""
        return {name: p.pid for name, p in self.processes.items()}

    def stop(self, timeout_s: float = 10.0) -> dict[str, int | None]:
        """Stop every process: SIGINT, then SIGTERM, then SIGKILL; return exit codes."""
        self._close_probe()
        for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0),
                          (signal.SIGKILL, 3.0)):
            alive = [p for p in self.processes.values() if p.popen.poll() is None]
            if not alive:
                break
            for p in alive:
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            for p in alive:
                try:
                    p.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        for p in self.processes.values():
            if p.reader is not None:
                p.reader.join(timeout=2.0)
        return {name: p.popen.poll() for name, p in self.processes.items()}

    def close(self) -> None:
        """Stop everything and remove temporary files."""
        self.stop()
        self._tmp.cleanup()

    def __enter__(self) -> GraphLauncher:
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- readiness over DDS ------------------------------------------------------------------
    def _ensure_probe(self):
        if self._probe is None:
            from tse_bringup.graph_probe import GraphProbe
            self._probe = GraphProbe(domain_id=self.domain_id)
        return self._probe

    def _close_probe(self) -> None:
        if self._probe is not None:
            self._probe.close()
            self._probe = None

    def wait_ready(self, timeout_s: float = 30.0) -> float:
        """Block until every node is discoverable, listed topics delivered and subscriptions matched.

        Returns the seconds it took; raises :class:`GraphNotReady` naming what is missing or
        :class:`NodeDied` when a node exits meanwhile.
        """
        probe = self._ensure_probe()
        t0 = time.monotonic()
        wanted_nodes = {(p.launch.name, p.namespace) for p in self.processes.values()}
        wanted_topics = set()
        for p in self.processes.values():
            for topic in p.launch.wait_for_topics:
                wanted_topics.add(topic if topic.startswith('/') else
                                  f"{p.namespace.rstrip('/')}/{topic}")
        wanted_subs = set()
        for p in self.processes.values():
            for topic in p.launch.wait_for_subscriptions:
                wanted_subs.add((p.launch.name, p.namespace, topic if topic.startswith('/') else
                                 f"{p.namespace.rstrip('/')}/{topic}"))
        probe.watch_topics(wanted_topics)
        while True:
            self.check()
            missing_nodes = wanted_nodes - probe.node_names()
            missing_topics = wanted_topics - probe.topics_with_data()
            missing_subs = {s for s in wanted_subs if not probe.subscribes(*s)}
            if not missing_nodes and not missing_topics and not missing_subs:
                return time.monotonic() - t0
            if time.monotonic() - t0 > timeout_s:
                nodes = sorted(ns.rstrip('/') + '/' + n for n, ns in missing_nodes)
                raise GraphNotReady(
                    f'graph {self.graph.name} not ready after {timeout_s:.0f} s: '
                    f'nodes missing {nodes}, topics without data {sorted(missing_topics)}, '
                    f'subscriptions not matched {sorted(f"{n}: {t}" for n, _, t in missing_subs)}')
            probe.spin(0.1)

    def supervise(self, stop_event: threading.Event, poll_s: float = 0.2) -> None:
        """Watch the graph until ``stop_event`` is set; raises NodeDied on an unrecoverable exit."""
        self._close_probe()
        while not stop_event.wait(poll_s):
            self.check()
