"""Certificates for the bus's secure mode (`causalnav certs DIR`): a certificate authority of
the deployment's own, and one key pair per identity, signed by it.

An identity is the certificate's common name: `causalnav-router` (the hub), `causalnav-<service>`
for each service, `causalnav-operator` (who may release an e-stop), `causalnav-tool` (monitor,
status: read only). The router runs Zenoh's mutual TLS with that CA and its access control
matches each peer by the common name of the certificate it showed (`shared/secure.py`), so a
peer without a certificate signed by this CA cannot connect, and one with a certificate of
another identity can do only what that identity may.

Files: `ca.pem` (the authority's certificate, which every process trusts), `ca.key` (kept by
the operator: it makes new identities), `<identity>.pem` and `<identity>.key` (a process's own;
keys are written 0600). ECDSA P-256, valid for `days` (default 825).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from collections.abc import Iterable
from pathlib import Path

from shared.keys import SERVICES

PREFIX = "causalnav-"
ROUTER = f"{PREFIX}router"
OPERATOR = f"{PREFIX}operator"
TOOL = f"{PREFIX}tool"


def identity(service: str) -> str:
    """The common name a service's certificate carries."""
    return f"{PREFIX}{service}"


def identities() -> list[str]:
    return [ROUTER, *(identity(s) for s in SERVICES), OPERATOR, TOOL]


def _write(path: Path, data: bytes, private: bool) -> None:
    path.write_bytes(data)
    if private:
        os.chmod(path, 0o600)


def make_certs(folder: Path, names: Iterable[str] | None = None, days: int = 825,
               hosts: Iterable[str] = ("localhost", "127.0.0.1")) -> list[Path]:
    """A CA (made once: an existing `ca.pem`/`ca.key` in `folder` is reused) and a key pair for
    each of `names` (default: every identity), valid for `hosts` (names and addresses the
    router is reached by: TLS checks them). Returns the files written."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    folder.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.UTC) - dt.timedelta(minutes=5)
    written: list[Path] = []

    def pem_key(key) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    ca_cert_path, ca_key_path = folder / "ca.pem", folder / "ca.key"
    if ca_cert_path.exists() and ca_key_path.exists():
        ca_key = serialization.load_pem_private_key(ca_key_path.read_bytes(), None)
        ca_cert = x509.load_pem_x509_certificate(ca_cert_path.read_bytes())
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{PREFIX}ca")])
        ca_cert = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
                   .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
                   .not_valid_before(now).not_valid_after(now + dt.timedelta(days=days))
                   .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                   .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                                content_commitment=False, key_encipherment=False,
                                                data_encipherment=False, key_agreement=False,
                                                encipher_only=False, decipher_only=False), critical=True)
                   .sign(ca_key, hashes.SHA256()))
        _write(ca_key_path, pem_key(ca_key), private=True)
        _write(ca_cert_path, ca_cert.public_bytes(serialization.Encoding.PEM), private=False)
        written += [ca_cert_path, ca_key_path]

    alt: list[x509.GeneralName] = []
    for host in hosts:
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            alt.append(x509.DNSName(host))
    for name in names or identities():
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
                .issuer_name(ca_cert.subject).public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(now).not_valid_after(now + dt.timedelta(days=days))
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                # every process both listens (peers mesh) and connects: server and client auth
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(x509.SubjectAlternativeName(alt), critical=False)
                .sign(ca_key, hashes.SHA256()))
        cert_path, key_path = folder / f"{name}.pem", folder / f"{name}.key"
        _write(key_path, pem_key(key), private=True)
        _write(cert_path, cert.public_bytes(serialization.Encoding.PEM), private=False)
        written += [cert_path, key_path]
    return written
