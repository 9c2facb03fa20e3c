"""Start script core: bring a graph of node processes up, watch it, bring it down.

ROS 2 ``launch`` is not available with the PyPI wheels, so :class:`GraphLauncher` does its job
for our graphs: each node runs as its own process (``python -m <module> --ros-args ...
--params-file ...``), its output lines are prefixed with its name, readiness is checked over
DDS (every node discoverable, every ``wait_for_topics`` topic delivering), a dying node stops
the graph with its name and exit code (or is restarted when its description says
``respawn``), and shutdown is SIGINT, then SIGTERM, then SIGKILL per process group. Children
get ``PR_SET_PDEATHSIG`` so that even a ``kill -9`` of the launcher leaves no orphans.

Sim time: a graph with a private clock has every node's ``/clock`` remapped to
``<namespace>/clock``, so several simulated lines run side by side in one domain. Before it
starts a node that publishes the clock, the launcher refuses with :class:`ClockConflict` when
that clock topic is taken (two simulators on one clock make sim time jump between them):
another launcher of this machine holds its lock file (``<tmp>/tse_clock_locks``, exact and
instant), or another publisher of the domain shows up over DDS (for :data:`CLOCK_CHECK_S`
before the start and while the graph comes up; this also sees other machines).
"""
from __future__ import annotations

import collections
import ctypes
import fcntl
import os
import re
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

from tse_bringup.graph_description import DEFAULT_NAMESPACE, GraphDescription, NodeLaunch
from tse_bringup.middleware import middleware_env

__all__ = ['GraphLauncher', 'NodeDied', 'GraphNotReady', 'NodeProcess', 'ClockConflict',
           'StopRequested', 'CLOCK_CHECK_S', 'clock_topic_of']

_PR_SET_PDEATHSIG = 1
# How long the launcher looks over DDS for another publisher of its clock topic before it
# starts its own (s, wall time). Discovery takes 0.02-3 s (a participant that misses the first
# announcements is seen at the next one, 3 s later), so this is a first look: the launchers of
# this machine are caught at once by the lock file, and a publisher seen later, while the graph
# comes up, stops the graph all the same.
CLOCK_CHECK_S = 1.0
# rmw's name of a node whose endpoints were discovered before its name was
_UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
_NAME_WAIT_S = 1.0          # how long a conflict waits for the other node's name (s)
_CLOCK_ADVICE = ('a second simulator on it would make sim time jump between the two. Give '
                 'this line its own clock (another --namespace, or --private-clock) or another '
                 '--domain-id.')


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


class ClockConflict(RuntimeError):
    """Another node of the domain already publishes on the graph's clock topic."""


class StopRequested(RuntimeError):
    """The stop event was set while the launcher waited (Ctrl-C or SIGTERM during start)."""


def clock_topic_of(namespace: str, private_clock: bool | None) -> str:
    """Clock topic of a graph under ``namespace``.

    ``private_clock`` True: ``<namespace>/clock``; False: ``/clock``; None (automatic):
    private unless the namespace is the default ``/tse``, so every namespaced line has its own
    sim time and the default line keeps the standard ``/clock``.
    """
    ns = '/' + namespace.strip('/')
    if private_clock is None:
        private_clock = ns != DEFAULT_NAMESPACE
    return f"{ns.rstrip('/')}/clock" if private_clock else '/clock'


class _ClockLock:
    """Exclusive claim of one clock topic of one domain by one launcher on this machine."""

    root = Path(tempfile.gettempdir()) / 'tse_clock_locks'

    def __init__(self, domain_id: int, topic: str, owner: str) -> None:
        slug = re.sub(r'[^A-Za-z0-9]+', '_', topic).strip('_')
        self.path = self.root / f'domain{domain_id}_{slug}.lock'
        self._fd = self._open()
        if self._fd < 0:        # another user's lock directory: the DDS check remains
            return
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(self._fd, 500, 0).decode(errors='replace').strip()
            os.close(self._fd)
            raise ClockConflict(holder or 'another launcher') from None
        try:
            os.ftruncate(self._fd, 0)
            os.pwrite(self._fd, owner.encode(), 0)
        except OSError:         # read-only (another user's file): locked all the same
            pass

    def _open(self) -> int:
        """A descriptor of the lock file (read-only if it is another user's), or -1."""
        try:
            self.root.mkdir(mode=0o777, exist_ok=True)
            return os.open(self.path, os.O_CREAT | os.O_RDWR, 0o666)
        except PermissionError:
            try:
                return os.open(self.path, os.O_RDONLY)
            except OSError:
                return -1

    def release(self) -> None:
        """Give the clock topic free (also happens when the process dies, even by kill -9)."""
        if self._fd >= 0:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = -1


def _params_value(value: Any) -> Any:
    """A parameter value as rcl reads it: a number list holding a float is all floats."""
    if isinstance(value, (list, tuple)) and value and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value) and any(
            isinstance(v, float) for v in value):
        return [float(v) for v in value]
    return value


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
    private_clock : bool or None
        True: remap ``/clock`` to ``<namespace>/clock`` (the graph's namespace) for every node,
        so that several simulated lines (each publishing its own sim time) run side by side in
        one domain; False: the shared ``/clock``; None: automatic, private unless the
        namespace is ``/tse`` (what ``tse up`` does).
    clock_check_s : float
        How long to look for another publisher of the clock topic before starting the
        graph's own (s); see :data:`CLOCK_CHECK_S`.
    """

    def __init__(self, graph: GraphDescription, *, domain_id: int | None = None,
                 use_sim_time: bool = False,
                 log_sink: IO[str] | Callable[[str], None] | None = None,
                 log_dir: Path | None = None, private_clock: bool | None = False,
                 clock_check_s: float = CLOCK_CHECK_S) -> None:
        self.graph = graph
        self.clock_topic = clock_topic_of(graph.namespace, private_clock)
        self.private_clock = self.clock_topic != '/clock'
        self.clock_check_s = clock_check_s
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
        self._clock_lock: _ClockLock | None = None

    # -- process management ------------------------------------------------------------------
    def _command(self, launch: NodeLaunch, namespace: str, params_file: Path) -> list[str]:
        cmd = [sys.executable, '-u', '-m', launch.module, *launch.extra_args, '--ros-args',
               '-r', f'__node:={launch.name}', '-r', f'__ns:={namespace}']
        if self.private_clock:
            cmd += ['-r', f'/clock:={self.clock_topic}']
        for f in launch.params_files:
            cmd += ['--params-file', str(f)]
        cmd += ['--params-file', str(params_file)]
        return cmd

    def _write_params(self, launch: NodeLaunch) -> Path:
        params = {'use_sim_time': self.use_sim_time,
                  **{k: _params_value(v) for k, v in launch.parameters.items()}}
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

    def start(self, stop_event: threading.Event | None = None) -> None:
        """Start every node process (does not wait for readiness).

        The clock publishers start last, once :meth:`check_clock_free` found no other
        publisher of the clock topic; the other nodes start meanwhile.

        Raises
        ------
        ClockConflict
            Another publisher is on the clock topic (no clock publisher was started).
        StopRequested
            ``stop_event`` was set during the clock check.
        """
        clock_nodes = [n for n in self.graph.nodes if n.publishes_clock]
        for launch in self.graph.nodes:
            if not launch.publishes_clock:
                self._spawn(launch)
        if clock_nodes:
            self._claim_clock()
            self.check_clock_free(self.clock_check_s, stop_event)
        for launch in clock_nodes:
            self._spawn(launch)

    def _claim_clock(self) -> None:
        """Take this machine's lock of the clock topic, or raise ClockConflict."""
        if self._clock_lock is not None:
            return
        nodes = ', '.join(f"{self.graph.namespace.rstrip('/')}/{n.name}"
                          for n in self.graph.nodes if n.publishes_clock)
        owner = f'{nodes} of graph {self.graph.name}, launcher pid {os.getpid()}'
        try:
            self._clock_lock = _ClockLock(self.domain_id, self.clock_topic, owner)
        except ClockConflict as exc:
            raise ClockConflict(
                f'graph {self.graph.name}: {self.clock_topic} already has a publisher in '
                f'domain {self.domain_id} ({exc} on this machine); {_CLOCK_ADVICE}') from None

    def check_clock_free(self, window_s: float, stop_event: threading.Event | None = None
                         ) -> None:
        """Look for another publisher on :attr:`clock_topic` for ``window_s`` (s, wall time).

        Raises :class:`ClockConflict` as soon as one is seen.
        """
        probe = self._ensure_probe()
        t0 = time.monotonic()
        seen_at = None
        while True:
            infos = probe.node.get_publishers_info_by_topic(self.clock_topic)
            if infos:   # nothing of ours publishes yet: any publisher is another graph's
                seen_at = time.monotonic() if seen_at is None else seen_at
                named = all(i.node_name != _UNKNOWN_NODE for i in infos)
                if named or time.monotonic() - seen_at >= _NAME_WAIT_S:
                    raise self._clock_conflict(infos)
            if stop_event is not None and stop_event.is_set():
                raise StopRequested('stopped during the clock check')
            if seen_at is None and time.monotonic() - t0 >= window_s:
                return
            probe.spin(0.05)

    def _raise_on_foreign_clock(self, probe: Any) -> None:
        """ClockConflict when a named node that is not this graph's publishes its clock.

        A publisher discovered before its node's name (rmw reports ``_NODE_NAME_UNKNOWN_``)
        is this graph's own more often than not; it is judged once named.
        """
        ours = {(p.launch.name, p.namespace) for p in self.processes.values()
                if p.launch.publishes_clock}
        infos = probe.node.get_publishers_info_by_topic(self.clock_topic)
        foreign = [i for i in infos if i.node_name != _UNKNOWN_NODE
                   and (i.node_name, i.node_namespace) not in ours]
        if foreign:
            raise self._clock_conflict(foreign)

    def _clock_conflict(self, infos: list[Any]) -> ClockConflict:
        """The error naming the other publishers of the clock topic."""
        who = sorted({'a node not yet named' if i.node_name == _UNKNOWN_NODE else
                      f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos})
        return ClockConflict(
            f'graph {self.graph.name}: {self.clock_topic} already has a publisher in domain '
            f'{self.domain_id} ({", ".join(who)}); {_CLOCK_ADVICE}')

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
        if self._clock_lock is not None:
            self._clock_lock.release()
            self._clock_lock = None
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

    def wait_ready(self, timeout_s: float = 30.0,
                   stop_event: threading.Event | None = None) -> float:
        """Block until every node is discoverable, listed topics delivered and subscriptions matched.

        Returns the seconds it took; raises :class:`GraphNotReady` naming what is missing,
        :class:`NodeDied` when a node exits meanwhile, :class:`ClockConflict` when another
        graph's node publishes on this graph's clock topic, and :class:`StopRequested` when
        ``stop_event`` is set.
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
        watch_clock = any(p.launch.publishes_clock for p in self.processes.values())
        while True:
            self.check()
            if stop_event is not None and stop_event.is_set():
                raise StopRequested(f'graph {self.graph.name}: stopped before it was ready')
            if watch_clock:
                self._raise_on_foreign_clock(probe)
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

    def supervise(self, stop_event: threading.Event, poll_s: float = 0.2,
                  duration_s: float | None = None) -> None:
        """Watch the graph until ``stop_event`` is set or ``duration_s`` (s, wall) passed.

        Raises :class:`NodeDied` on an unrecoverable exit.
        """
        self._close_probe()
        deadline = None if not duration_s else time.monotonic() + duration_s
        while not stop_event.wait(poll_s):
            self.check()
            if deadline is not None and time.monotonic() >= deadline:
                return
