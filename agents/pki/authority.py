"""A factory CA and the identity folders it issues (`minifab pki init` / `minifab pki issue`); pure file I/O.

Layout of a factory PKI folder ``DIR``::

    DIR/ca/ca.pem          the factory CA's certificate
    DIR/ca/ca-key.pem      the CA's private key (0600; never copied into an identity folder)
    DIR/identities.json    every identity issued: {"identities": {name: role}}
    DIR/<name>/            one identity folder (0700): cert.pem, key.pem (0600), ca.pem, factory.json

An identity's certificate has its name as common name and its role as organisational unit, subject alternative
names ``localhost``, ``127.0.0.1`` and the ``hosts`` asked for (the names TLS endpoints use). Keys are ECDSA P-256.
Every issue rewrites ``factory.json`` (the identity table the access control is generated from) in every identity
folder under ``DIR``.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from minifab.agents.errors import InputError
from minifab.protocol.keys import KeyNameError, check_name
from minifab.protocol.tls import CA_FILE, CERT_FILE, FACTORY_FILE, KEY_FILE, ROLES

__all__ = ["CA_KEY_FILE", "Issued", "ensure_identities", "ensure_identity", "init_ca", "issue", "registry"]

CA_DIR = "ca"
CA_KEY_FILE = "ca-key.pem"
REGISTRY_FILE = "identities.json"
CA_YEARS = 10
CERT_DAYS = 825


@dataclass(frozen=True)
class Issued:
    """One identity folder written by `issue`."""

    name: str
    role: str
    folder: Path


def _write(path: Path, data: bytes, mode: int) -> None:
    """Write ``data`` to ``path`` created with ``mode`` (never readable by others, even for a moment)."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    with os.fdopen(fd, "wb") as out:
        out.write(data)
    os.chmod(tmp, mode)
    os.replace(tmp, path)


def _private_dir(path: Path) -> None:
    path.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(path, 0o700)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def init_ca(root: Path, factory: str = "minifab") -> Path:
    """Create the factory CA under ``root`` (refused if one exists); the CA certificate's path."""
    ca_dir = root / CA_DIR
    if (ca_dir / CA_KEY_FILE).exists():
        raise InputError(f"pki init {root}: a factory CA already exists ({ca_dir / CA_KEY_FILE})")
    _private_dir(root)
    _private_dir(ca_dir)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "minifab"),
                      x509.NameAttribute(NameOID.COMMON_NAME, f"{factory} factory CA")])
    now = dt.datetime.now(dt.UTC)
    cert = (
        x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=365 * CA_YEARS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                     content_commitment=False, key_encipherment=False, data_encipherment=False,
                                     key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    _write(ca_dir / CA_KEY_FILE, _key_pem(key), 0o600)
    _write(ca_dir / CA_FILE, cert.public_bytes(serialization.Encoding.PEM), 0o644)
    _write(root / REGISTRY_FILE, json.dumps({"identities": {}}, indent=2).encode(), 0o600)
    return ca_dir / CA_FILE


def _load_ca(root: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    ca_dir = root / CA_DIR
    try:
        cert = x509.load_pem_x509_certificate((ca_dir / CA_FILE).read_bytes())
        key = serialization.load_pem_private_key((ca_dir / CA_KEY_FILE).read_bytes(), password=None)
    except FileNotFoundError:
        raise InputError(f"pki {root}: no factory CA there (run `minifab pki init {root}` first)") from None
    except (OSError, ValueError) as error:
        raise InputError(f"pki {root}: cannot read the factory CA: {error}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise InputError(f"pki {root}: {ca_dir / CA_KEY_FILE} is not an EC key")
    return cert, key


def registry(root: Path) -> dict[str, str]:
    """Every identity issued under ``root``: name -> role."""
    path = root / REGISTRY_FILE
    try:
        table = json.loads(path.read_text(encoding="utf-8"))["identities"]
        return {str(k): str(v) for k, v in dict(table).items()}
    except FileNotFoundError:
        return {}
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise InputError(f"pki {path}: not an identity table ({error})") from None


def _san(hosts: Iterable[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for host in ("localhost", "127.0.0.1", *hosts):
        try:
            entry: x509.GeneralName = x509.IPAddress(ipaddress.ip_address(host))
        except ValueError:
            entry = x509.DNSName(host)
        if entry not in names:
            names.append(entry)
    return x509.SubjectAlternativeName(names)


def issue(root: Path, name: str, role: str, hosts: Iterable[str] = ()) -> Issued:
    """Issue (or renew) identity ``name`` with ``role``: its folder ``root/<name>`` with cert, key and CA cert."""
    try:
        check_name(name, f"--{role}")
    except KeyNameError as error:
        raise InputError(str(error)) from None
    if role not in ROLES:
        raise InputError(f"role {role!r}: must be one of {', '.join(ROLES)}")
    if name in (CA_DIR, REGISTRY_FILE) or name.startswith("."):
        raise InputError(f"--{role} {name}: that name is taken by the PKI folder's own files (or hidden)")
    known = registry(root)
    if known.get(name, role) != role:
        raise InputError(f"--{role} {name}: already issued as a {known[name]}")
    ca_cert, ca_key = _load_ca(root)
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    subject = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "minifab"),
                         x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, role),
                         x509.NameAttribute(NameOID.COMMON_NAME, name)])
    cert = (
        x509.CertificateBuilder().subject_name(subject).issuer_name(ca_cert.subject).public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=CERT_DAYS))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_san(hosts), critical=False)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                       critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    folder = root / name
    _private_dir(folder)
    _write(folder / KEY_FILE, _key_pem(key), 0o600)
    _write(folder / CERT_FILE, cert.public_bytes(serialization.Encoding.PEM), 0o644)
    _write(folder / CA_FILE, ca_cert.public_bytes(serialization.Encoding.PEM), 0o644)
    known[name] = role
    _write(root / REGISTRY_FILE, json.dumps({"identities": dict(sorted(known.items()))}, indent=2).encode(), 0o600)
    _refresh_tables(root, known)
    return Issued(name, role, folder)


def _refresh_tables(root: Path, known: dict[str, str]) -> None:
    """Write the identity table into every identity folder under ``root``."""
    data = json.dumps({"identities": dict(sorted(known.items()))}, indent=2).encode()
    for other in known:
        if (root / other / CERT_FILE).is_file():
            _write(root / other / FACTORY_FILE, data, 0o644)


def ensure_identity(root: Path, name: str, role: str, hosts: Iterable[str] = ()) -> Path:
    """The identity folder of ``name`` under the factory PKI ``root``, issued now if it is missing."""
    folder = root / name
    if registry(root).get(name) == role and all((folder / f).is_file() for f in (CERT_FILE, KEY_FILE, CA_FILE)):
        if not (folder / FACTORY_FILE).is_file():
            _refresh_tables(root, registry(root))
        return folder
    return issue(root, name, role, hosts).folder


def ensure_identities(root: Path, roles: dict[str, str], hosts: dict[str, list[str]] | None = None) -> dict[str, Path]:
    """`ensure_identity` for every ``name -> role`` at once (a launcher calls it before it starts anything: a
    process reads the identity table once, at start)."""
    hosts = hosts or {}
    return {name: ensure_identity(root, name, role, hosts.get(name, ())) for name, role in roles.items()}
