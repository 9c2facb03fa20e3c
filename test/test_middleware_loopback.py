"""The loopback rule: every DDS socket of our nodes is bound to loopback only."""
from __future__ import annotations

import ipaddress
import subprocess
import sys

from std_msgs.msg import Float64

from tse_bringup.middleware import MiddlewareConfigError, configure_middleware, middleware_env
from tse_bringup.testing.ros_processes import NodeSubprocess, socket_addresses_of

import pytest


def _allowed(addr: str) -> bool:
    ip = ipaddress.ip_address(addr)
    # A multicast group address is a membership, not an interface binding; the profile's
    # interfaceWhiteList restricts which interface joins it (checked via /proc/net/igmp).
    return ip.is_loopback or ip.is_multicast


def _igmp_users() -> dict[tuple[str, str], int]:
    """(device, group) -> users, from /proc/net/igmp (machine-wide, hence the baseline)."""
    out: dict[tuple[str, str], int] = {}
    device = None
    for line in open('/proc/net/igmp').read().splitlines()[1:]:
        if line and not line[0].isspace():
            device = line.split()[1]
        elif line.strip() and device is not None:
            cols = line.split()
            out[(device, cols[0])] = int(cols[1])
    return out


def test_two_nodes_in_two_processes_bind_loopback_only(domain_id, test_node):
    baseline = _igmp_users()
    procs = [NodeSubprocess('tse_bringup.testing.publisher_node', domain_id, name=f'pub{i}',
                            params={'topics': [f'x{i}'], 'rate_hz': 20.0}) for i in (1, 2)]
    try:
        boxes = [test_node.subscribe(Float64, f'/x{i}') for i in (1, 2)]
        test_node.wait_until(lambda: all(len(b) >= 3 for b in boxes), 20.0,
                             what='both publishers delivering')
        for proc in procs:
            addrs = socket_addresses_of(proc.pid)
            assert addrs, 'a DDS participant holds sockets'
            bad = [a for a in addrs if not _allowed(a[1])]
            assert not bad, f'non-loopback sockets of pid {proc.pid}: {bad}'
        during = _igmp_users()
        grown = {k: (baseline.get(k, 0), v) for k, v in during.items()
                 if k[0] != 'lo' and v > baseline.get(k, 0)}
        assert not grown, f'multicast groups joined off loopback by our nodes: {grown}'
    finally:
        for proc in procs:
            proc.stop()


def test_missing_profile_refuses_to_start(tmp_path):
    env = middleware_env()
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(tmp_path / 'missing.xml')
    res = subprocess.run([sys.executable, '-m', 'tse_bringup.testing.publisher_node'],
                         env=env, capture_output=True, text=True, timeout=30)
    assert res.returncode == 2
    assert 'refusing to start' in res.stderr


def test_configure_middleware_sets_shipped_profile_and_rejects_other_rmw(tmp_path):
    env: dict[str, str] = {}
    path = configure_middleware(env)
    assert path.is_file() and 'interfaceWhiteList' in path.read_text()
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(path)
    assert env['RMW_IMPLEMENTATION'] == 'rmw_fastrtps_cpp'
    with pytest.raises(MiddlewareConfigError, match='Fast DDS profile only'):
        configure_middleware({'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'})
    custom = tmp_path / 'plant.xml'
    custom.write_text('<dds/>')
    assert configure_middleware({'FASTRTPS_DEFAULT_PROFILES_FILE': str(custom)}) == custom
