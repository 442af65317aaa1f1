"""Certificates of the factory CA, and the operator's signed authorization that travels with a ``ForceRelease``.

A force-release is issued by an operator but broadcast by whichever node received the operator's query, so the
node's name proves nothing. The operator signs a claim (factory, courier, the courier's newest incarnation any live
node reported, issue time, nonce) with its private key and attaches its certificate; the token (``auth`` of
`minifab.protocol.messages.ForceRelease`) is ``base64url(certificate DER) "." base64url(claim JSON) "."
base64url(ECDSA signature)``. A voter holding a
`ForceAuthority` (the factory CA's certificate) accepts a force-release only if the certificate was issued by that
CA, is valid now, has the role ``operator``, and signed exactly this factory and courier (`check_force`, which
returns the operator and the signed incarnation). The incarnation makes a recorded token useless once the courier
is back: `minifab.protocol.force_release` applies it only while the courier has not been heard of in a newer
incarnation (docs/deployment.md, "What an attacker can do").
"""

from __future__ import annotations

import base64
import datetime as dt
import json
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from minifab.protocol.errors import ProtocolError

if TYPE_CHECKING:
    from minifab.protocol.tls import TlsSession

__all__ = [
    "CertificateError",
    "ForceAuthority",
    "ForceClaim",
    "authority_of",
    "read_identity",
    "sign_force",
    "verify_certificate",
]

MAX_TOKEN_CHARS = 8192


class CertificateError(ProtocolError):
    """A certificate or token that does not prove what it claims (wrong CA, expired, wrong role, bad signature)."""


def _load_cert(path: Path) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(Path(path).read_bytes())
    except (OSError, ValueError) as error:
        raise CertificateError(f"{path}: not a PEM certificate ({error})") from None


def _attribute(cert: x509.Certificate, oid: x509.ObjectIdentifier) -> str:
    values = cert.subject.get_attributes_for_oid(oid)
    return str(values[0].value) if values else ""


def verify_certificate(cert: x509.Certificate, ca: x509.Certificate, now: float | None = None) -> tuple[str, str]:
    """``(common name, role)`` of ``cert`` if ``ca`` issued it and it is valid at ``now``; `CertificateError`."""
    if cert.issuer != ca.subject:
        raise CertificateError(f"certificate of {cert.subject.rfc4514_string()} was not issued by the factory CA")
    try:
        key = ca.public_key()
        if not isinstance(key, ec.EllipticCurvePublicKey) or cert.signature_hash_algorithm is None:
            raise CertificateError("the factory CA's key is not an EC key")
        key.verify(cert.signature, cert.tbs_certificate_bytes, ec.ECDSA(cert.signature_hash_algorithm))
    except InvalidSignature:
        raise CertificateError(
            f"certificate of {cert.subject.rfc4514_string()} does not verify with the factory CA's key"
        ) from None
    moment = dt.datetime.fromtimestamp(time.time() if now is None else now, dt.UTC)
    if not cert.not_valid_before_utc <= moment <= cert.not_valid_after_utc:
        raise CertificateError(f"certificate of {cert.subject.rfc4514_string()} is not valid now")
    name = _attribute(cert, NameOID.COMMON_NAME)
    role = _attribute(cert, NameOID.ORGANIZATIONAL_UNIT_NAME)
    if not name or not role:
        raise CertificateError(f"certificate of {cert.subject.rfc4514_string()} names no identity or role")
    return name, role


def read_identity(cert_path: Path, ca_path: Path) -> tuple[str, str]:
    """``(common name, role)`` of the certificate file ``cert_path``, checked against the CA file ``ca_path``."""
    return verify_certificate(_load_cert(cert_path), _load_cert(ca_path))


@dataclass(frozen=True)
class ForceClaim:
    """What an operator signs: force-release incarnations up to ``incarnation`` of ``courier`` of ``factory``, at unix
    time ``issued``."""

    factory: str
    courier: str
    operator: str
    incarnation: int
    issued: int
    nonce: str

    def to_bytes(self) -> bytes:
        """The canonical bytes that are signed."""
        return json.dumps(
            {"f": self.factory, "c": self.courier, "o": self.operator, "i": self.incarnation, "t": self.issued,
             "n": self.nonce},
            sort_keys=True, separators=(",", ":"),
        ).encode()


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).rstrip(b"=").decode()


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


def sign_force(folder: Path, factory: str, courier: str, incarnation: int, now: float | None = None) -> str:
    """The authorization token of a force-release of ``courier``'s incarnations up to ``incarnation`` (the newest any
    live node reported), signed with the identity folder ``folder``."""
    from minifab.protocol.tls import CA_FILE, CERT_FILE, KEY_FILE

    cert = _load_cert(folder / CERT_FILE)
    name, role = verify_certificate(cert, _load_cert(folder / CA_FILE))
    if role != "operator":
        raise CertificateError(f"{folder}: the certificate of {name!r} has role {role!r}, not operator")
    try:
        key = serialization.load_pem_private_key((folder / KEY_FILE).read_bytes(), password=None)
    except (OSError, ValueError) as error:
        raise CertificateError(f"{folder / KEY_FILE}: not a PEM private key ({error})") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertificateError(f"{folder / KEY_FILE}: not an EC private key")
    claim = ForceClaim(factory, courier, name, incarnation, int(time.time() if now is None else now),
                       secrets.token_hex(8))
    data = claim.to_bytes()
    signature = key.sign(data, ec.ECDSA(hashes.SHA256()))
    return ".".join((_b64(cert.public_bytes(serialization.Encoding.DER)), _b64(data), _b64(signature)))


@dataclass(frozen=True)
class ForceAuthority:
    """A voter's check of force-release tokens: the factory CA's certificate and this factory's name."""

    ca: x509.Certificate
    factory: str
    _seen: dict[tuple[str, str], tuple[str, int]] = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def from_file(cls, ca_path: Path, factory: str) -> ForceAuthority:
        """The authority of the CA certificate file ``ca_path``."""
        return cls(_load_cert(ca_path), factory)

    def check_force(self, token: str, courier: str) -> tuple[str, int]:
        """(the operator's name, the incarnation it signed) if ``token`` authorizes force-releasing ``courier`` here;
        `CertificateError` why not."""
        if (token, courier) in self._seen:
            return self._seen[token, courier]
        if not token:
            raise CertificateError("force-release carries no operator authorization")
        if len(token) > MAX_TOKEN_CHARS or token.count(".") != 2:
            raise CertificateError("force-release authorization is not a token")
        try:
            cert_b64, claim_b64, sig_b64 = token.split(".")
            cert = x509.load_der_x509_certificate(_unb64(cert_b64))
            data, signature = _unb64(claim_b64), _unb64(sig_b64)
            claim = json.loads(data)
        except (ValueError, TypeError) as error:
            raise CertificateError(f"force-release authorization cannot be read: {error}") from None
        name, role = verify_certificate(cert, self.ca)
        if role != "operator":
            raise CertificateError(f"force-release signed by {role} {name!r}, not by an operator")
        key = cert.public_key()
        if not isinstance(key, ec.EllipticCurvePublicKey):
            raise CertificateError(f"certificate of {name!r} holds no EC key")
        try:
            key.verify(signature, data, ec.ECDSA(hashes.SHA256()))
        except InvalidSignature:
            raise CertificateError(f"force-release signature does not verify with {name!r}'s certificate") from None
        if not isinstance(claim, dict) or claim.get("f") != self.factory or claim.get("c") != courier:
            raise CertificateError(
                f"operator {name!r} signed a force-release of {claim.get('c')!r} in factory {claim.get('f')!r}, "
                f"not of {courier!r} in {self.factory!r}"
            )
        if claim.get("o") != name:
            raise CertificateError(f"force-release claim names operator {claim.get('o')!r}, signed by {name!r}")
        incarnation = claim.get("i")
        if type(incarnation) is not int or incarnation < 0:
            raise CertificateError(f"force-release claim of {name!r} names no incarnation")
        if len(self._seen) < 1024:
            self._seen[token, courier] = (name, incarnation)
        return name, incarnation


def authority_of(tls: TlsSession | None) -> Callable[[str, str], tuple[str, int]] | None:
    """The force-release check of a node whose session is ``tls`` (None without TLS: any force-release is believed,
    the insecure plain development set-up)."""
    if tls is None:
        return None
    return ForceAuthority.from_file(tls.identity.ca, tls.factory).check_force
