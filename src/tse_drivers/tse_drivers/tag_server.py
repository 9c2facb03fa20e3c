"""An OPC UA server exposing a tag table's address space (the device side of the PLC bridge).

Used by the virtual PLC of ``tse_sim`` and by the bridge's tests: every tag of the table
becomes a variable with the table's node id and data type, every command tag a writable
variable.  Values are written with an explicit status code and source timestamp, so tests and
the virtual PLC can produce exactly what a real PLC may send (Bad status, NaN, out-of-range,
late or missing timestamps).  Security (None / Basic256Sha256 Sign / SignAndEncrypt), a
username/password list and a list of trusted client certificates are optional.  The server
listens on ``127.0.0.1`` unless told otherwise.
"""
from __future__ import annotations

import logging
import socket
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from tse_drivers.interface import DriverConfigError
from tse_drivers.tag_table import TagTable

__all__ = ['TagServerSettings', 'TagServer', 'free_tcp_port']

_logger = logging.getLogger(__name__)


def free_tcp_port(host: str = '127.0.0.1') -> int:
    """A TCP port that was free a moment ago (bind to port 0 and release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@dataclass(frozen=True)
class TagServerSettings:
    """How the server listens and whom it lets in.

    Parameters
    ----------
    port : int
        TCP port (1..65535).
    host : str
        Listen address (loopback by default).
    security_modes : tuple of str
        Offered endpoints, from 'None', 'Sign', 'SignAndEncrypt' (the secured ones use
        Basic256Sha256 and need ``certificate`` and ``private_key``).
    certificate, private_key : str
        Server application instance certificate and key files.
    users : mapping of str to str
        Username -> password; when given, anonymous login is refused.
    trusted_client_certificates : tuple of str
        Client certificate files accepted; empty = accept any certificate.
    application_uri : str
        The server's application URI (must be in its certificate).
    write_only_commands : bool
        Command variables are writable but not readable (a DAC-like one-way path).
    """

    port: int
    host: str = '127.0.0.1'
    security_modes: tuple[str, ...] = ('None',)
    certificate: str = ''
    private_key: str = ''
    users: Mapping[str, str] = field(default_factory=dict)
    trusted_client_certificates: tuple[str, ...] = ()
    application_uri: str = 'urn:tse:zsk25:virtual_plc'
    write_only_commands: bool = False

    def __post_init__(self) -> None:
        if not 1 <= self.port <= 65535:
            raise DriverConfigError(f'port must be in 1..65535, got {self.port}')
        bad = set(self.security_modes) - {'None', 'Sign', 'SignAndEncrypt'}
        if bad or not self.security_modes:
            raise DriverConfigError(f'security_modes {self.security_modes} invalid')
        if set(self.security_modes) - {'None'} and not (self.certificate and self.private_key):
            raise DriverConfigError('secured endpoints need certificate and private_key')

    @property
    def url(self) -> str:
        return f'opc.tcp://{self.host}:{self.port}/tse/plc/'


class _PasswordUsers:
    """asyncua user manager checking a username/password list."""

    def __init__(self, users: Mapping[str, str]) -> None:
        self._users = dict(users)

    def get_user(self, iserver: Any, username: str | None = None, password: str | None = None,
                 certificate: Any = None) -> Any:
        from asyncua.crypto.permission_rules import User, UserRole
        if username is not None and self._users.get(username) == password:
            return User(role=UserRole.User, name=username)
        return None


class TagServer:
    """The OPC UA server of a tag table (run its coroutines on one event loop).

    Parameters
    ----------
    table : TagTable
        Address space to expose.
    settings : TagServerSettings
        Listening and security.
    """

    def __init__(self, table: TagTable, settings: TagServerSettings) -> None:
        self.table = table
        self.settings = settings
        self._server: Any = None
        self._nodes: dict[str, Any] = {}
        self._vt: dict[str, Any] = {}
        self._write_only: dict[Any, Any] = {}
        self.running = False

    @property
    def url(self) -> str:
        return self.settings.url

    @property
    def started(self) -> bool:
        """The address space exists (values can be written), on the network or paused."""
        return self._server is not None

    async def start(self, initial: Mapping[str, float] | None = None) -> None:
        """Build the address space and listen.

        Parameters
        ----------
        initial : mapping of topic to float, optional
            Initial engineering values of tags and commands (others start at the low end of
            their range, command tags at their guard's safe value or low bound).
        """
        from asyncua import Server, ua
        from asyncua.crypto.permission_rules import SimpleRoleRuleset

        logging.getLogger('asyncua').setLevel(logging.CRITICAL)
        s = self.settings
        users = _PasswordUsers(s.users) if s.users else None
        server = Server(user_manager=users)
        await server.init()
        # The server's CurrentTime loop ticks once a second and makes stop() wait for it; no
        # client of the bridge reads CurrentTime, so it stays off (stop is then immediate).
        server.disable_clock()
        server.set_endpoint(s.url)
        server.set_server_name('TSE virtual ZSK-25 PLC')
        await server.set_application_uri(s.application_uri)
        policies = []
        for mode in s.security_modes:
            policies.append({'None': ua.SecurityPolicyType.NoSecurity,
                             'Sign': ua.SecurityPolicyType.Basic256Sha256_Sign,
                             'SignAndEncrypt': ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt
                             }[mode])
        server.set_security_policy(policies, permission_ruleset=SimpleRoleRuleset())
        if s.users:
            server.set_identity_tokens([ua.UserNameIdentityToken])
        if s.certificate:
            await server.load_certificate(s.certificate)
            await server.load_private_key(s.private_key)
        if s.trusted_client_certificates:
            server.set_certificate_validator(
                await _pinned_validator(s.trusted_client_certificates))
        uri = self.table.namespace_uri or 'urn:tse:zsk25:plc'
        idx = await server.register_namespace(uri)
        used = {t.node_id.namespace for t in (*self.table.tags, *self.table.commands)}
        if used - {0, 1, idx}:
            raise DriverConfigError(
                f'tag table uses namespace(s) {sorted(used)}, the server registered {idx}')
        folder = await server.nodes.objects.add_object(ua.NodeId('ZSK25', idx), f'{idx}:ZSK25')
        initial = dict(initial or {})
        for tag in self.table.tags:
            vt = getattr(ua.VariantType, tag.data_type)
            start = initial.get(tag.topic, tag.valid.low)
            node = await folder.add_variable(ua.NodeId.from_string(str(tag.node_id)),
                                             f'{idx}:{tag.topic}', tag.raw_for(start), vt)
            self._nodes[tag.topic] = node
            self._vt[tag.topic] = vt
        for cmd in self.table.commands:
            vt = getattr(ua.VariantType, cmd.data_type)
            g = cmd.guard
            start = initial.get(cmd.topic, g.safe_value if g.safe_value is not None else g.low)
            node = await folder.add_variable(ua.NodeId.from_string(str(cmd.node_id)),
                                             f'{idx}:{cmd.topic}', cmd.raw_for(start), vt)
            await node.set_writable()
            self._nodes[cmd.topic] = node
            self._vt[cmd.topic] = vt
            if s.write_only_commands:
                # CurrentWrite without CurrentRead: a write-only (DAC-like) set-point.  asyncua
                # does not enforce CurrentRead, so the setter keeps the written value aside and
                # leaves BadNotReadable in the node for clients to read.
                await node.unset_attr_bit(ua.AttributeIds.AccessLevel, ua.AccessLevel.CurrentRead)
                await node.unset_attr_bit(ua.AttributeIds.UserAccessLevel,
                                          ua.AccessLevel.CurrentRead)
                self._write_only[node.nodeid] = server.read_attribute_value(node.nodeid)
                server.set_attribute_value_setter(node.nodeid, self._write_only_setter)
                await server.write_attribute_value(
                    node.nodeid, ua.DataValue(StatusCode=ua.StatusCode(
                        ua.StatusCodes.BadNotReadable)))
        await server.start()
        self._server = server
        self.running = True

    async def stop(self) -> None:
        """Stop listening and drop every session."""
        if self._server is not None:
            server, self._server = self._server, None
            self.running = False
            await server.stop()

    async def pause_network(self) -> None:
        """Close the listening socket and every client connection (the server 'goes away'
        from the network while its address space and values stay)."""
        if self._server is not None and self._server.bserver is not None:
            await self._server.bserver.stop()
            self.running = False

    async def resume_network(self) -> None:
        """Listen again on the same port after :meth:`pause_network`."""
        if self._server is not None and self._server.bserver is not None and not self.running:
            await self._server.bserver.start()
            self.running = True

    async def write_raw(self, topic: str, raw: Any, status: int = 0,
                        source_time: datetime | None | bool = True) -> None:
        """Write a raw value with a status code and a source timestamp.

        Parameters
        ----------
        topic : str
            Tag topic.
        raw : object
            Raw value (converted to the tag's variant type).
        status : int
            OPC UA StatusCode value (0 = Good).
        source_time : datetime, None or True
            Source timestamp; True = now, None = no source timestamp.
        """
        from asyncua import ua
        now = datetime.now(timezone.utc)
        ts = now if source_time is True else source_time
        variant = ua.Variant(None) if raw is None else ua.Variant(raw, self._vt[topic])
        dv = ua.DataValue(variant, StatusCode=ua.StatusCode(status), SourceTimestamp=ts,
                          ServerTimestamp=now)
        await self._server.write_attribute_value(self._nodes[topic].nodeid, dv)

    async def write_value(self, topic: str, value: float, status: int = 0,
                          source_time: datetime | None | bool = True) -> None:
        """Write an engineering value (scaled and rounded into the tag's data type)."""
        tag = self.table.tag(topic)
        await self.write_raw(topic, tag.raw_for(value), status, source_time)

    async def write_values(self, values: Mapping[str, float | None],
                           bad_status: int = 0x80310000) -> None:
        """Write several engineering values with one timestamp; None -> Bad status.

        ``bad_status`` defaults to ``BadNoCommunication`` (no value from the sensor).
        """
        from asyncua import ua
        now = datetime.now(timezone.utc)
        for topic, value in values.items():
            if value is None:
                dv = ua.DataValue(ua.Variant(None), StatusCode=ua.StatusCode(bad_status),
                                  SourceTimestamp=now, ServerTimestamp=now)
                await self._server.write_attribute_value(self._nodes[topic].nodeid, dv)
            else:
                await self.write_value(topic, value, 0, now)

    def _write_only_setter(self, node_data: Any, attr: Any, value: Any) -> None:
        from asyncua import ua
        code = None if value.StatusCode is None else value.StatusCode.value
        if code == ua.StatusCodes.BadNotReadable:
            node_data.attributes[attr].value = value
            return
        self._write_only[node_data.nodeid] = value
        node_data.attributes[attr].value = ua.DataValue(
            StatusCode=ua.StatusCode(ua.StatusCodes.BadNotReadable))

    def read_command(self, topic: str) -> float | None:
        """Engineering value of a command variable as last written by a client."""
        cmd = self.table.command(topic)
        nodeid = self._nodes[topic].nodeid
        dv = self._write_only.get(nodeid) or self._server.read_attribute_value(nodeid)
        if dv.StatusCode is not None and not dv.StatusCode.is_good():
            return None
        raw = None if dv.Value is None else dv.Value.Value
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            return None
        return cmd.scale.to_engineering(raw)

    async def set_command(self, topic: str, value: float) -> None:
        """Set a command variable from the device side (operator at the HMI, PLC restart)."""
        cmd = self.table.command(topic)
        await self.write_raw(topic, cmd.raw_for(value))


async def _pinned_validator(paths: Iterable[str]) -> Any:
    """A certificate validator accepting only the given client certificates."""
    from asyncua import ua
    from asyncua.common.utils import ServiceError
    from asyncua.crypto import uacrypto

    trusted = set()
    for p in paths:
        if not Path(p).is_file():
            raise DriverConfigError(f'trusted client certificate {p} not found')
        cert = await uacrypto.load_certificate(p)
        trusted.add(uacrypto.der_from_x509(cert))

    async def validate(cert: Any, app_description: Any) -> None:
        if uacrypto.der_from_x509(cert) not in trusted:
            raise ServiceError(ua.StatusCodes.BadCertificateUntrusted)

    return validate
