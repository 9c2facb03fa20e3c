"""Helpers for node-level tests: private domain ids, node subprocesses, a test-side node.

Every test that touches DDS takes its own ``ROS_DOMAIN_ID`` from :func:`claim_domain_id`
(a lock file per id, so concurrent test runs on one machine never share a domain), starts the
nodes under test as real processes with :class:`NodeSubprocess` (loopback profile, own process
group, killed in teardown) and talks to them from a :class:`TestNode` in a private context.
Discovery is waited for by polling (:func:`wait_until`), never by a fixed sleep.
"""
from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from tse_bringup.middleware import middleware_env

__all__ = ['DomainLease', 'claim_domain_id', 'NodeSubprocess', 'TestNode', 'wait_until',
           'socket_addresses_of']

_LOCK_DIR = Path(tempfile.gettempdir()) / 'tse_domain_locks'


class DomainLease:
    """An exclusive claim on one ROS domain id, held until :meth:`release`."""

    def __init__(self, domain_id: int, fd: int) -> None:
        self.domain_id = domain_id
        self._fd = fd

    def release(self) -> None:
        if self._fd >= 0:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.release()


def claim_domain_id(low: int = 1, high: int = 39) -> DomainLease:
    """Claim a domain id in ``[low, high]`` no other process of this machine holds.

    Starts from a pid-dependent offset so that concurrent runs spread over the range.
    """
    _LOCK_DIR.mkdir(exist_ok=True)
    span = high - low + 1
    start = os.getpid() % span
    for i in range(span):
        domain = low + (start + i) % span
        fd = os.open(_LOCK_DIR / f'{domain}.lock', os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        return DomainLease(domain, fd)
    raise RuntimeError(f'no free ROS domain id in {low}..{high}')


def wait_until(predicate: Callable[[], bool], timeout_s: float, poll: Callable[[], None] |
               None = None, what: str = 'condition') -> float:
    """Poll ``predicate`` (calling ``poll`` between tries) until true; return seconds taken."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            raise TimeoutError(f'{what} not reached within {timeout_s} s')
        if poll is not None:
            poll()
        else:
            time.sleep(0.02)
    return time.monotonic() - t0


class NodeSubprocess:
    """A node run as ``python -m module --ros-args ...`` in its own process group."""

    def __init__(self, module: str, domain_id: int, *, name: str | None = None,
                 namespace: str | None = None, params: dict[str, Any] | None = None,
                 params_file: str | Path | None = None, ros_args: Sequence[str] = (),
                 args: Sequence[str] = (), env: dict[str, str] | None = None) -> None:
        self.env = middleware_env(env, domain_id=domain_id)
        cmd = [sys.executable, '-u', '-m', module, *args, '--ros-args']
        if name:
            cmd += ['-r', f'__node:={name}']
        if namespace:
            cmd += ['-r', f'__ns:={namespace}']
        if params_file:
            cmd += ['--params-file', str(params_file)]
        for key, value in (params or {}).items():
            cmd += ['-p', f'{key}:={_ros_arg_value(value)}']
        cmd += list(ros_args)
        self.cmd = cmd
        self.lines: list[str] = []
        self.popen = subprocess.Popen(cmd, env=self.env, stdin=subprocess.DEVNULL,
                                      stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      text=True, start_new_session=True)
        self._reader = threading.Thread(target=self._pump, daemon=True)
        self._reader.start()

    def _pump(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.append(line.rstrip('\n'))

    @property
    def pid(self) -> int:
        return self.popen.pid

    def output(self) -> str:
        """Everything the process printed so far."""
        return '\n'.join(self.lines)

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the process group."""
        try:
            os.killpg(self.popen.pid, sig)
        except ProcessLookupError:
            pass

    def wait(self, timeout_s: float) -> int:
        """Wait for exit; return the exit code."""
        code = self.popen.wait(timeout=timeout_s)
        self._reader.join(timeout=2.0)
        return code

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGINT, then SIGKILL after ``timeout_s``; return the exit code."""
        if self.popen.poll() is None:
            self.signal(signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGKILL)
                self.popen.wait(timeout=5.0)
        self._reader.join(timeout=2.0)
        return self.popen.returncode

    def __enter__(self) -> NodeSubprocess:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()


def _ros_arg_value(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(_ros_arg_value(v) for v in value) + ']'
    if isinstance(value, str):
        return value
    return repr(value)


class TestNode:
    """A node in a private context for the test side (subscribe, call services, params)."""

    __test__ = False  # not a pytest test class

    def __init__(self, domain_id: int, name: str = 'tse_test_client',
                 use_sim_time: bool = False) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.parameter import Parameter

        from tse_bringup.middleware import configure_middleware
        configure_middleware()
        self._rclpy = rclpy
        self.domain_id = domain_id
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        overrides = [Parameter('use_sim_time', value=True)] if use_sim_time else []
        self.node = Node(name, context=self.context, parameter_overrides=overrides)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received: dict[str, list[Any]] = {}

    def subscribe(self, msg_type: Any, topic: str, depth: int = 1000) -> list[Any]:
        """Collect every message of ``topic`` into the returned (live) list."""
        box = self.received.setdefault(topic, [])
        self.node.create_subscription(msg_type, topic, box.append, depth)
        return box

    def spin(self, duration_s: float = 0.05) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def wait_until(self, predicate: Callable[[], bool], timeout_s: float = 10.0,
                   what: str = 'condition') -> float:
        return wait_until(predicate, timeout_s, poll=lambda: self.spin(0.02), what=what)

    def call(self, srv_type: Any, name: str, request: Any, timeout_s: float = 10.0) -> Any:
        """Call a service (waiting for it to appear) and return the response."""
        client = self.node.create_client(srv_type, name)
        self.wait_until(client.service_is_ready, timeout_s, what=f'service {name}')
        future = client.call_async(request)
        self.wait_until(future.done, timeout_s, what=f'response of {name}')
        self.node.destroy_client(client)
        return future.result()

    def set_parameters(self, node_fqn: str, values: dict[str, Any],
                       timeout_s: float = 10.0) -> list[Any]:
        """Set parameters of a remote node; return the SetParametersResult list."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        return list(self.call(SetParameters, f'{node_fqn}/set_parameters', req,
                              timeout_s).results)

    def get_parameters(self, node_fqn: str, names: list[str], timeout_s: float = 10.0) -> list:
        """Python values of remote parameters."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python
        req = GetParameters.Request(names=names)
        res = self.call(GetParameters, f'{node_fqn}/get_parameters', req, timeout_s)
        return [parameter_value_to_python(v) for v in res.values]

    def describe_parameters(self, node_fqn: str, names: list[str],
                            timeout_s: float = 10.0) -> list:
        """ParameterDescriptor of remote parameters."""
        from rcl_interfaces.srv import DescribeParameters
        req = DescribeParameters.Request(names=names)
        return list(self.call(DescribeParameters, f'{node_fqn}/describe_parameters', req,
                              timeout_s).descriptors)

    def node_visible(self, name: str, namespace: str = '/') -> bool:
        return (name, namespace) in self.node.get_node_names_and_namespaces()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> TestNode:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def socket_addresses_of(pid: int) -> list[tuple[str, str, int]]:
    """(protocol, local address, port) of every inet socket the process holds (from /proc)."""
    inodes = set()
    fd_dir = Path(f'/proc/{pid}/fd')
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith('socket:['):
            inodes.add(target[8:-1])
    found = []
    for proto in ('udp', 'tcp', 'udp6', 'tcp6'):
        path = Path(f'/proc/{pid}/net/{proto}')
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            cols = line.split()
            if len(cols) > 9 and cols[9] in inodes:
                addr_hex, port_hex = cols[1].split(':')
                found.append((proto, _decode_addr(addr_hex), int(port_hex, 16)))
    return found


def _decode_addr(addr_hex: str) -> str:
    import ipaddress
    raw = bytes.fromhex(addr_hex)
    if len(raw) == 4:
        return str(ipaddress.IPv4Address(raw[::-1]))
    words = [raw[i:i + 4][::-1] for i in range(0, 16, 4)]
    return str(ipaddress.IPv6Address(b''.join(words)))
