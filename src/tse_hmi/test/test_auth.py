"""Users, password hashes, roles, sessions, rate limits and the tse-hmi-user command."""
from __future__ import annotations

import io
import json
import stat

import pytest

from tse_hmi import user_cli
from tse_hmi.auth import (AuthError, RateLimiter, SessionStore, UserStore, allowed,
                          hash_password, verify_password)


def test_hash_is_salted_scrypt_and_verifies():
    a, b = hash_password('correct horse'), hash_password('correct horse')
    assert a != b and a.startswith('scrypt$16384$8$1$')
    assert verify_password('correct horse', a) and verify_password('correct horse', b)
    assert not verify_password('wrong horse', a)
    assert not verify_password('x', 'md5$abc') and not verify_password('x', 'garbage')


def test_user_store_file(tmp_path):
    path = tmp_path / 'users.json'
    s = UserStore(path)
    s.add('anna', 'secret-pass', 'operator')
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert 'secret-pass' not in path.read_text()
    again = UserStore(path)
    assert again.authenticate('anna', 'secret-pass') == 'operator'
    assert again.authenticate('anna', 'nope-nope') is None
    assert again.authenticate('bob', 'secret-pass') is None
    with pytest.raises(AuthError, match='exists'):
        again.add('anna', 'other-pass', 'viewer')
    again.add('anna', 'other-pass', 'engineer', replace=True)
    assert UserStore(path).listing() == [('anna', 'engineer')]
    with pytest.raises(AuthError, match='at least 8'):
        again.add('bob', 'short', 'viewer')
    with pytest.raises(AuthError, match='role'):
        again.add('bob', 'long-enough', 'admin')
    with pytest.raises(AuthError, match='user name'):
        again.add('bad name!', 'long-enough', 'viewer')
    again.remove('anna')
    assert len(UserStore(path)) == 0
    with pytest.raises(AuthError, match='no user'):
        again.remove('anna')
    path.write_text(json.dumps({'users': {'x': {'role': 'root', 'hash': 'scrypt$1'}}}))
    with pytest.raises(AuthError, match='unreadable'):
        UserStore(path)


@pytest.mark.parametrize('role, action, ok', [
    ('viewer', 'setpoint', False), ('viewer', 'ack', False), ('operator', 'setpoint', True),
    ('operator', 'manual', True), ('operator', 'mode', True), ('operator', 'ack', True),
    ('operator', 'tune', False), ('engineer', 'tune', True), ('engineer', 'mode', True),
    ('operator', 'launch', False), ('root', 'mode', False),
    # the MI loop's reset clears memory, changes no setting: operator; the soft sensor's
    # bias reset discards the lab calibration: engineer
    ('viewer', 'reset_controller', False), ('operator', 'reset_controller', True),
    ('operator', 'reset_bias', False), ('engineer', 'reset_bias', True),
    ('viewer', 'reset_bias', False),
])
def test_permissions(role, action, ok):
    assert allowed(role, action) is ok


def test_sessions_expire_and_csrf():
    now = [0.0]
    s = SessionStore(idle_s=10.0, lifetime_s=25.0, clock=lambda: now[0])
    a = s.create('anna', 'operator')
    assert s.get(a.token) is a and s.get(None) is None and s.get('forged') is None
    assert s.check_csrf(a, a.csrf) and not s.check_csrf(a, 'x') and not s.check_csrf(a, None)
    now[0] = 9.0
    assert s.get(a.token) is a
    now[0] = 18.0
    assert s.get(a.token) is a     # touched at 9
    now[0] = 26.0
    assert s.get(a.token) is None  # lifetime
    b = s.create('bob', 'viewer')
    now[0] = 37.0
    assert s.get(b.token) is None  # idle
    c = s.create('carl', 'viewer')
    s.drop_user('carl')
    assert s.get(c.token) is None


def test_rate_limiter():
    now = [0.0]
    r = RateLimiter(rate=2.0, burst=3.0, clock=lambda: now[0])
    assert [r.allow('u') for _ in range(4)] == [True, True, True, False]
    assert r.allow('other')
    now[0] = 0.5
    assert r.allow('u') and not r.allow('u')
    with pytest.raises(ValueError):
        RateLimiter(0.0, 1.0)


def test_user_cli(tmp_path, monkeypatch, capsys):
    path = str(tmp_path / 'u.json')
    monkeypatch.setattr('sys.stdin', io.StringIO('a-long-password\n'))
    assert user_cli.main(['--users-file', path, 'add', 'anna', '--role', 'operator',
                          '--password-stdin']) == 0
    assert user_cli.main(['--users-file', path, 'list']) == 0
    assert 'anna\toperator' in capsys.readouterr().out
    monkeypatch.setattr('sys.stdin', io.StringIO('short\n'))
    assert user_cli.main(['--users-file', path, 'add', 'bob', '--role', 'viewer',
                          '--password-stdin']) == 1
    assert 'at least 8' in capsys.readouterr().err
    assert user_cli.main(['--users-file', path, 'remove', 'anna']) == 0
    assert user_cli.main(['--users-file', path, 'remove', 'anna']) == 1


def test_user_cli_takes_the_users_file_after_the_subcommand(tmp_path, monkeypatch, capsys):
    path = str(tmp_path / 'u.json')
    monkeypatch.setattr('sys.stdin', io.StringIO('a-long-password\n'))
    assert user_cli.main(['add', 'anna', '--role', 'operator', '--users-file', path,
                          '--password-stdin']) == 0
    assert user_cli.main(['list', '--users-file', path]) == 0
    assert 'anna\toperator' in capsys.readouterr().out
    assert user_cli.main(['list']) == 2
    assert '--users-file is required' in capsys.readouterr().err


def test_tse_hmi_command_line():
    import argparse

    from tse_hmi.cli import register_hmi, register_hmi_user, ros_args
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest='command', required=True)
    register_hmi(sub)
    register_hmi_user(sub)
    args = ap.parse_args(['hmi', '--users-file', '/etc/tse/users.json', '--line', '/line1/tse',
                          '--line', '/line2/tse', '--sim-time'])
    assert ros_args(args) == [
        '--ros-args', '-r', '__node:=hmi', '-p', 'users_file:=/etc/tse/users.json',
        '-p', 'host:=127.0.0.1', '-p', 'port:=8080', '-p', 'lines:=[/line1/tse,/line2/tse]',
        '-p', 'use_sim_time:=true']
    args = ap.parse_args(['hmi-user', '--users-file', 'u.json', 'list'])
    assert args.func.__name__ == 'run'
