"""Mutual TLS of a protocol session: an identity folder (``--tls DIR``) and the Zenoh config entries it gives.

An identity folder holds one identity's certificate (``cert.pem``, common name = the identity, organisational unit
= its role), its private key (``key.pem``, owner-only), the factory CA's certificate (``ca.pem``; never the CA's
key) and ``factory.json``, the factory's identities and their roles (what `minifab.protocol.acl` builds the access
control from). `minifab pki` writes such folders (docs/deployment.md).

With TLS on, every endpoint must be ``tls/``: a plain ``tcp/`` endpoint is refused (`EndpointError`) unless
``allow_plain``. The listener and the connector both present the identity's certificate and require the peer's
(``enable_mtls``): a peer without a certificate of the factory CA cannot open a link.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from minifab.protocol.errors import ProtocolError

__all__ = [
    "CA_FILE",
    "CERT_FILE",
    "FACTORY_FILE",
    "KEY_FILE",
    "ROLES",
    "TlsError",
    "TlsIdentity",
    "TlsSession",
    "check_tls_endpoints",
    "session_entries",
    "tls_entries",
]

CA_FILE = "ca.pem"
CERT_FILE = "cert.pem"
KEY_FILE = "key.pem"
FACTORY_FILE = "factory.json"
#: The roles an identity may have (its certificate's organisational unit).
ROLES = ("courier", "operator", "router", "viewer")


class TlsError(ProtocolError):
    """An identity folder that is missing, incomplete, or not an identity of the kind asked for."""


@dataclass(frozen=True)
class TlsIdentity:
    """One identity folder: the paths of its files, its common name and role, the factory's identities."""

    folder: Path
    name: str
    role: str
    identities: Mapping[str, str]  # common name -> role, from factory.json
    allow_plain: bool = False

    @property
    def ca(self) -> Path:
        """The factory CA's certificate."""
        return self.folder / CA_FILE

    @property
    def cert(self) -> Path:
        """This identity's certificate."""
        return self.folder / CERT_FILE

    @property
    def key(self) -> Path:
        """This identity's private key."""
        return self.folder / KEY_FILE

    @classmethod
    def load(cls, folder: str | Path, *, allow_plain: bool = False, where: str = "--tls") -> TlsIdentity:
        """Read the identity folder ``folder`` (`TlsError` naming the file and what is wrong)."""
        from minifab.protocol.operator_auth import CertificateError, read_identity

        folder = Path(folder)
        if not folder.is_dir():
            raise TlsError(f"{where} {folder}: no such folder (make one with `minifab pki issue`)")
        for name in (CA_FILE, CERT_FILE, KEY_FILE, FACTORY_FILE):
            if not (folder / name).is_file():
                raise TlsError(f"{where} {folder}: missing {name} (an identity folder of `minifab pki issue`)")
        try:
            name, role = read_identity(folder / CERT_FILE, folder / CA_FILE)
        except CertificateError as error:
            raise TlsError(f"{where} {folder}: {error}") from None
        try:
            table = json.loads((folder / FACTORY_FILE).read_text(encoding="utf-8"))["identities"]
            identities = {str(k): str(v) for k, v in dict(table).items()}
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise TlsError(f"{where} {folder / FACTORY_FILE}: not a factory identity table ({error})") from None
        bad = sorted(k for k, v in identities.items() if v not in ROLES)
        if bad:
            raise TlsError(f"{where} {folder / FACTORY_FILE}: unknown role for {bad} (roles: {', '.join(ROLES)})")
        return cls(folder, name, role, identities, allow_plain)

    def expect(self, name: str, role: str, where: str = "--tls") -> TlsIdentity:
        """This identity if it is ``name`` with role ``role``; `TlsError` otherwise."""
        if self.role != role or self.name != name:
            raise TlsError(
                f"{where} {self.folder}: certificate of {self.role} {self.name!r}, but this process is "
                f"{role} {name!r}"
            )
        return self


def check_tls_endpoints(endpoints: Iterable[str], allow_plain: bool) -> None:
    """With TLS on, refuse every non-``tls/`` endpoint unless ``allow_plain`` (`TlsError` naming it)."""
    if allow_plain:
        return
    for endpoint in endpoints:
        if not endpoint.startswith("tls/"):
            raise TlsError(
                f"endpoint {endpoint!r}: --tls is on, so endpoints must be tls/HOST:PORT (plain links carry no "
                "identity); pass --allow-plain to accept it anyway"
            )


def tls_entries(identity: TlsIdentity) -> dict[str, object]:
    """The ``transport/link/tls`` entries of a session with ``identity`` (mutual TLS, both directions)."""
    return {
        "transport/link/tls/root_ca_certificate": str(identity.ca),
        "transport/link/tls/enable_mtls": True,
        "transport/link/tls/listen_private_key": str(identity.key),
        "transport/link/tls/listen_certificate": str(identity.cert),
        "transport/link/tls/connect_private_key": str(identity.key),
        "transport/link/tls/connect_certificate": str(identity.cert),
    }


@dataclass(frozen=True)
class TlsSession:
    """What a session needs for TLS: its identity, the factory (whose access control it holds), the roster."""

    identity: TlsIdentity
    factory: str
    couriers: tuple[str, ...] = ()


def session_entries(tls: TlsSession) -> dict[str, object]:
    """Every config entry of a TLS session: `tls_entries` and the factory's ``access_control``."""
    from minifab.protocol.acl import access_control

    return {**tls_entries(tls.identity),
            "access_control": access_control(tls.factory, tls.identity.identities, tls.couriers)}
