"""Security settings of the PLC bridge's OPC UA session.

Supported: security policy ``None`` or ``Basic256Sha256`` with message security mode
``None``, ``Sign`` or ``SignAndEncrypt``; the client's application instance certificate and
key (create them with :mod:`tse_drivers.certs`); an optional pinned server certificate
(without it the server certificate is taken from the endpoint, which authenticates nothing);
anonymous or username/password login.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tse_drivers.interface import DriverConfigError

__all__ = ['POLICIES', 'MODES', 'SecuritySettings']

POLICIES = ('None', 'Basic256Sha256')
MODES = ('None', 'Sign', 'SignAndEncrypt')


@dataclass(frozen=True)
class SecuritySettings:
    """How the bridge opens its secure channel and session.

    Parameters
    ----------
    policy : {'None', 'Basic256Sha256'}
        Security policy.
    mode : {'None', 'Sign', 'SignAndEncrypt'}
        Message security mode ('None' exactly when the policy is 'None').
    certificate, private_key : str
        Client certificate (DER or PEM) and private key (PEM) files; required with security.
    private_key_password : str
        Password of an encrypted private key ('' = not encrypted).
    server_certificate : str
        Pinned server certificate file ('' = take the one the endpoint presents).
    username, password : str
        User login ('' = anonymous).
    application_uri : str
        The client's application URI; must be in the certificate's SubjectAltName.
    """

    policy: str = 'None'
    mode: str = 'None'
    certificate: str = ''
    private_key: str = ''
    private_key_password: str = ''
    server_certificate: str = ''
    username: str = ''
    password: str = ''
    application_uri: str = 'urn:tse:plc_bridge'

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise DriverConfigError(f'security.policy {self.policy!r} not one of {POLICIES}')
        if self.mode not in MODES:
            raise DriverConfigError(f'security.mode {self.mode!r} not one of {MODES}')
        if (self.policy == 'None') != (self.mode == 'None'):
            raise DriverConfigError(
                f"security.mode {self.mode!r} does not go with policy {self.policy!r}: "
                "policy 'None' needs mode 'None' and Basic256Sha256 needs Sign or "
                "SignAndEncrypt")
        if self.policy != 'None':
            for name in ('certificate', 'private_key'):
                if not getattr(self, name):
                    raise DriverConfigError(
                        f'security.{name} is required with policy {self.policy}')
        if self.password and not self.username:
            raise DriverConfigError('security.password given without security.username')
        if not self.application_uri:
            raise DriverConfigError('security.application_uri must not be empty')

    @property
    def secured(self) -> bool:
        return self.policy != 'None'

    def warnings(self) -> list[str]:
        """Weak points of the configuration, to log at start-up."""
        out = []
        if self.secured and not self.server_certificate:
            out.append('security.server_certificate not set: the server certificate is taken '
                       'from the endpoint unchecked (pin it in production)')
        if self.username and not self.secured:
            out.append('username/password over a channel without security: the server must '
                       'encrypt the password token, else it travels in clear')
        return out

    def check_files(self) -> None:
        """Raise DriverConfigError when a configured file does not exist."""
        for name in ('certificate', 'private_key', 'server_certificate'):
            path = getattr(self, name)
            if path and not Path(path).is_file():
                raise DriverConfigError(f'security.{name}: file {path} not found')

    async def apply(self, client: Any) -> None:
        """Configure an ``asyncua.Client`` before ``connect()`` (may contact the server)."""
        from asyncua import ua
        from asyncua.crypto import security_policies

        client.application_uri = self.application_uri
        if self.username:
            client.set_user(self.username)
            client.set_password(self.password)
        if not self.secured:
            return
        self.check_files()
        await client.set_security(
            security_policies.SecurityPolicyBasic256Sha256,
            certificate=self.certificate, private_key=self.private_key,
            private_key_password=self.private_key_password or None,
            server_certificate=self.server_certificate or None,
            mode=getattr(ua.MessageSecurityMode, self.mode))
