"""Start-up refusals checked in process: users file, listening address, TLS files."""
from __future__ import annotations

import pytest

from tse_hmi.web_server import ServerConfig, is_loopback


@pytest.mark.parametrize('host, ok', [('127.0.0.1', True), ('::1', True), ('localhost', True),
                                      ('0.0.0.0', False), ('10.20.0.15', False),
                                      ('plant-hmi', False)])
def test_loopback_only_without_tls(host, ok):
    assert is_loopback(host) is ok
    cfg = ServerConfig(host=host)
    if ok:
        cfg.check()
    else:
        with pytest.raises(ValueError, match='needs TLS'):
            cfg.check()


def test_tls_files_checked(tmp_path):
    with pytest.raises(ValueError, match='together'):
        ServerConfig(host='0.0.0.0', tls_cert='c.pem').check()
    with pytest.raises(ValueError, match='does not exist'):
        ServerConfig(host='0.0.0.0', tls_cert=str(tmp_path / 'c.pem'),
                     tls_key=str(tmp_path / 'k.pem')).check()
    (tmp_path / 'c.pem').write_text('x')
    (tmp_path / 'k.pem').write_text('x')
    ServerConfig(host='0.0.0.0', tls_cert=str(tmp_path / 'c.pem'),
                 tls_key=str(tmp_path / 'k.pem')).check()


def test_users_file_must_exist_and_hold_a_user(ros_context, tmp_path):
    from rclpy.parameter import Parameter

    from tse_hmi.hmi_node import HmiNode

    def make(path):
        return HmiNode(context=ros_context, parameter_overrides=[
            Parameter('users_file', value=str(path)), Parameter('port', value=0)])
    with pytest.raises(ValueError, match='does not exist'):
        make(tmp_path / 'missing.json')
    empty = tmp_path / 'empty.json'
    empty.write_text('{"users": {}}')
    with pytest.raises(ValueError, match='has no user'):
        make(empty)
    broken = tmp_path / 'broken.json'
    broken.write_text('{"users": ')
    with pytest.raises(ValueError, match='unreadable'):
        make(broken)
