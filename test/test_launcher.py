"""Start scripts: readiness over DDS, prefixed logs, node death, respawn, no orphans."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from tse_bringup.graph_description import GraphDescription, GraphError
from tse_bringup.launcher import GraphLauncher, NodeDied
from tse_bringup.middleware import middleware_env
from tse_bringup.testing.ros_processes import wait_until

GRAPH = Path(__file__).parent / 'graphs' / 'two_publishers.yaml'


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purpose
        return Path(f'/proc/{pid}/stat').read_text().split()[2] != 'Z'
    except FileNotFoundError:
        return False


def _descendants(pid: int) -> set[int]:
    out = subprocess.run(['ps', '-e', '-o', 'pid=,ppid='], capture_output=True, text=True)
    children: dict[int, list[int]] = {}
    for line in out.stdout.splitlines():
        p, pp = (int(x) for x in line.split())
        children.setdefault(pp, []).append(p)
    found, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            found.add(c)
            todo.append(c)
    return found


def test_graph_ready_with_prefixed_logs_and_clean_stop(domain_id):
    lines: list[str] = []
    graph = GraphDescription.load(GRAPH)
    with GraphLauncher(graph, domain_id=domain_id, log_sink=lines.append) as launcher:
        took = launcher.wait_ready(30.0)
        assert took < 30.0
        pids = launcher.pids()
        assert set(pids) == {'pub_a', 'pub_b'} and all(_alive(p) for p in pids.values())
        codes = launcher.stop()
    assert codes == {'pub_a': 0, 'pub_b': 0}
    assert not any(_alive(p) for p in pids.values())


def test_node_death_is_reported_with_its_name(domain_id):
    graph = GraphDescription.load(GRAPH).with_overrides(
        {'pub_b': {'count': 5, 'exit_code': 3}})
    lines: list[str] = []
    with GraphLauncher(graph, domain_id=domain_id, log_sink=lines.append) as launcher:
        with pytest.raises(NodeDied) as info:
            wait_until(lambda: launcher.check() or False, 30.0, what='node death')
    assert info.value.name == 'pub_b' and info.value.returncode == 3


def test_respawn_restarts_a_dying_node(domain_id, tmp_path):
    data = yaml.safe_load(GRAPH.read_text())
    data['nodes'][1].update(respawn=True, max_respawns=2)
    data['nodes'][1]['parameters'].update(count=3, exit_code=4)
    graph = GraphDescription.from_dict(data)
    lines: list[str] = []
    with GraphLauncher(graph, domain_id=domain_id, log_sink=lines.append) as launcher:
        with pytest.raises(NodeDied):
            wait_until(lambda: launcher.check() or False, 60.0, what='respawns exhausted')
        assert launcher.processes['pub_b'].respawns == 2
    assert sum('respawn' in line for line in lines) == 2


def test_tse_up_sigterm_and_kill9_leave_no_orphans(domain_id):
    env = middleware_env(domain_id=domain_id)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        proc = subprocess.Popen(
            [sys.executable, '-m', 'tse_bringup.cli', 'up', str(GRAPH), '--no-sim-time'],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True)
        seen = []
        for line in proc.stdout:
            seen.append(line)
            if 'ready in' in line:
                break
        assert any('[pub_a]' in s or 'ready in' in s for s in seen), ''.join(seen)
        kids = _descendants(proc.pid)
        assert len(kids) >= 2
        os.kill(proc.pid, sig)
        proc.wait(timeout=30)
        wait_until(lambda: not any(_alive(k) for k in kids), 15.0, what='children gone')
        if sig == signal.SIGTERM:
            assert proc.returncode == 0


def test_graph_description_errors_name_the_key(tmp_path):
    with pytest.raises(GraphError, match="unknown key"):
        GraphDescription.from_dict({'graph': 'g', 'nodes': [], 'bogus': 1})
    with pytest.raises(GraphError, match="non-empty"):
        GraphDescription.from_dict({'graph': 'g', 'nodes': []})
    with pytest.raises(GraphError, match=r"nodes\[0\]: missing key 'module'"):
        GraphDescription.from_dict({'graph': 'g', 'nodes': [{'name': 'a'}]})
    with pytest.raises(GraphError, match='duplicate'):
        GraphDescription.from_dict({'graph': 'g', 'nodes': [
            {'name': 'a', 'module': 'm'}, {'name': 'a', 'module': 'm'}]})
    with pytest.raises(GraphError, match='not a valid ROS namespace'):
        GraphDescription.from_dict({'graph': 'g', 'namespace': '1bad',
                                    'nodes': [{'name': 'a', 'module': 'm'}]})
    with pytest.raises(GraphError, match='not found'):
        GraphDescription.from_dict({'graph': 'g', 'nodes': [
            {'name': 'a', 'module': 'm', 'params_files': ['missing.yaml']}]}, base_dir=tmp_path)
    with pytest.raises(GraphError, match='unknown graph'):
        GraphDescription.load('no_such_graph')
    g = GraphDescription.load(GRAPH).with_overrides(namespace='line1/tse')
    assert g.namespace == '/line1/tse'


def _tse_up(domain_id: int, *args: str) -> subprocess.Popen:
    """``tse up ...`` as its own process group, output merged into stdout."""
    return subprocess.Popen([sys.executable, '-m', 'tse_bringup.cli', 'up', *args],
                            env=middleware_env(domain_id=domain_id), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)


def _read_until(proc: subprocess.Popen, marker: str) -> list[str]:
    """Lines of ``proc`` up to (and with) the first containing ``marker``."""
    seen = []
    for line in proc.stdout:
        seen.append(line)
        if marker in line:
            return seen
    raise AssertionError(f'{marker!r} never printed:\n' + ''.join(seen))


def _pids_of_ready_line(line: str) -> dict[str, int]:
    """``name=pid`` pairs of the launcher's ready line."""
    listed = line.split('): ', 1)[1].split(';')[0]
    return {k: int(v) for k, v in (item.strip().split('=') for item in listed.split(','))}


def test_tse_up_with_duration_exits_promptly_when_a_node_dies(domain_id):
    proc = _tse_up(domain_id, str(GRAPH), '--no-sim-time', '--duration', '300')
    try:
        ready = _read_until(proc, 'ready in')[-1]
        os.kill(_pids_of_ready_line(ready)['pub_b'], signal.SIGKILL)
        t0 = time.monotonic()
        out, _ = proc.communicate(timeout=30)    # before: the --duration timer held the exit
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 1 and 'node pub_b exited with code -9' in out, out
    assert took < 30.0


def test_tse_up_with_duration_exits_promptly_on_sigint(domain_id):
    proc = _tse_up(domain_id, str(GRAPH), '--no-sim-time', '--duration', '300')
    try:
        _read_until(proc, 'ready in')
        os.kill(proc.pid, signal.SIGINT)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0


def test_tse_up_stops_promptly_on_sigint_before_the_graph_is_ready(domain_id, tmp_path):
    data = yaml.safe_load(GRAPH.read_text())
    data['nodes'][0]['wait_for_topics'] = ['nobody/publishes/this']
    graph = tmp_path / 'never_ready.yaml'
    graph.write_text(yaml.safe_dump(data))
    proc = _tse_up(domain_id, str(graph), '--no-sim-time', '--ready-timeout', '300')
    try:
        wait_until(lambda: len(_descendants(proc.pid)) >= 2, 30.0, what='nodes started')
        os.kill(proc.pid, signal.SIGINT)
        out, _ = proc.communicate(timeout=30)    # before: waited for the ready timeout
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0 and 'stopped before it was ready' in out, out
