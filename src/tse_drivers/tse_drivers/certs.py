"""Self-signed OPC UA application instance certificates (for the PLC bridge and test servers).

OPC UA (Part 6, 6.2.2) wants an RSA certificate whose SubjectAltName holds the application
URI (and the host's DNS names / IP addresses) and whose key usage allows signing and key
encipherment.  This helper writes such a certificate (DER) and its private key (PEM, PKCS#8,
optionally encrypted)::

    python -m tse_drivers.certs --out ~/.tse/pki --name plc_bridge \\
        --uri urn:tse:plc_bridge --host localhost --ip 127.0.0.1

creates ``plc_bridge_cert.der`` and ``plc_bridge_key.pem``.  Give the certificate to the PLC's
trust list and point the bridge's ``security.certificate`` / ``security.private_key``
parameters at the files.  The ``--uri`` must equal the bridge's ``security.application_uri``.
"""
from __future__ import annotations

import argparse
import datetime
import ipaddress
import sys
from collections.abc import Sequence
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import rsa
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

__all__ = ['generate_certificate', 'main']


def generate_certificate(cert_path: str | Path, key_path: str | Path, application_uri: str,
                         common_name: str, hostnames: Sequence[str] = ('localhost',),
                         ip_addresses: Sequence[str] = ('127.0.0.1',), days: int = 365,
                         key_size: int = 2048, key_password: str | None = None
                         ) -> tuple[Path, Path]:
    """Write a self-signed application instance certificate and its key.

    Parameters
    ----------
    cert_path, key_path : path
        Output files: certificate (DER) and private key (PEM, PKCS#8).
    application_uri : str
        The application's URI (put in the SubjectAltName; must match the client's or
        server's ``application_uri``).
    common_name : str
        Subject CN.
    hostnames, ip_addresses : sequence of str
        DNS names and IP addresses added to the SubjectAltName.
    days : int
        Validity, days (> 0).
    key_size : int
        RSA modulus bits (>= 2048 for Basic256Sha256).
    key_password : str, optional
        Encrypt the private key with this password.

    Returns
    -------
    (Path, Path)
        The certificate and key paths.
    """
    if not application_uri:
        raise ValueError('application_uri must not be empty')
    if days <= 0:
        raise ValueError(f'days must be > 0, got {days}')
    if key_size < 2048:
        raise ValueError(f'key_size must be >= 2048 for Basic256Sha256, got {key_size}')
    cert_path, key_path = Path(cert_path), Path(key_path)
    key = rsa.generate_private_key(public_exponent=65537, key_size=key_size)
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    now = datetime.datetime.now(datetime.timezone.utc)
    alt: list[x509.GeneralName] = [x509.UniformResourceIdentifier(application_uri)]
    alt += [x509.DNSName(h) for h in hostnames]
    alt += [x509.IPAddress(ipaddress.ip_address(a)) for a in ip_addresses]
    cert = (
        x509.CertificateBuilder()
        .subject_name(name).issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.SubjectAlternativeName(alt), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.KeyUsage(
            digital_signature=True, content_commitment=True, key_encipherment=True,
            data_encipherment=True, key_agreement=False, key_cert_sign=True, crl_sign=False,
            encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage(
            [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                       critical=False)
        .sign(key, hashes.SHA256())
    )
    encryption: serialization.KeySerializationEncryption = (
        serialization.BestAvailableEncryption(key_password.encode()) if key_password
        else serialization.NoEncryption())
    cert_path.parent.mkdir(parents=True, exist_ok=True)
    key_path.parent.mkdir(parents=True, exist_ok=True)
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.DER))
    key_path.write_bytes(key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, encryption))
    key_path.chmod(0o600)
    return cert_path, key_path


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``python -m tse_drivers.certs --out DIR --name NAME --uri URI``."""
    ap = argparse.ArgumentParser(description='Create a self-signed OPC UA certificate.')
    ap.add_argument('--out', required=True, help='output directory')
    ap.add_argument('--name', required=True, help='file stem and certificate CN')
    ap.add_argument('--uri', required=True, help='application URI (SubjectAltName)')
    ap.add_argument('--host', action='append', default=None, help='DNS name (repeatable)')
    ap.add_argument('--ip', action='append', default=None, help='IP address (repeatable)')
    ap.add_argument('--days', type=int, default=365)
    ap.add_argument('--key-password', default=None, help='encrypt the private key')
    a = ap.parse_args(argv)
    out = Path(a.out)
    cert, key = generate_certificate(
        out / f'{a.name}_cert.der', out / f'{a.name}_key.pem', a.uri, a.name,
        hostnames=a.host or ['localhost'], ip_addresses=a.ip or ['127.0.0.1'], days=a.days,
        key_password=a.key_password)
    print(f'certificate: {cert}\nprivate key: {key}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
