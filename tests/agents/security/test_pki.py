"""`minifab pki`: the factory CA and identity folders (permissions, common name, role, chain), the operator's
force-release tokens, the TLS session entries and the generated access control."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import NameOID

from minifab.agents.errors import InputError
from minifab.agents.pki.authority import ensure_identity, init_ca, issue
from minifab.protocol.acl import access_control
from minifab.protocol.operator_auth import CertificateError, ForceAuthority, read_identity, sign_force
from minifab.protocol.tls import TlsError, TlsIdentity, TlsSession, session_entries
from minifab.protocol.zenoh_config import SessionSettings


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pki") / "factory"
    init_ca(root, "f")
    issue(root, "C1", "courier", hosts=["10.1.2.3", "host-a"])
    issue(root, "C2", "courier")
    issue(root, "alice", "operator")
    return root


@pytest.fixture(scope="module")
def rogue(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("rogue") / "factory"
    init_ca(root, "f")
    issue(root, "alice", "operator")
    issue(root, "C1", "courier")
    return root


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_identity_folders_are_owner_only_and_hold_no_ca_key(pki):
    assert mode(pki) == 0o700 and mode(pki / "ca") == 0o700 and mode(pki / "ca" / "ca-key.pem") == 0o600
    folder = pki / "C1"
    assert mode(folder) == 0o700 and mode(folder / "key.pem") == 0o600
    assert sorted(p.name for p in folder.iterdir()) == ["ca.pem", "cert.pem", "factory.json", "key.pem"]
    assert (folder / "ca.pem").read_bytes() == (pki / "ca" / "ca.pem").read_bytes()
    assert json.loads((folder / "factory.json").read_text())["identities"] == {
        "C1": "courier", "C2": "courier", "alice": "operator"}  # refreshed in every folder by later issues


def test_certificate_names_the_identity_its_role_and_hosts(pki):
    cert = x509.load_pem_x509_certificate((pki / "C1" / "cert.pem").read_bytes())
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "C1"
    assert cert.subject.get_attributes_for_oid(NameOID.ORGANIZATIONAL_UNIT_NAME)[0].value == "courier"
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["localhost", "host-a"]
    assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1", "10.1.2.3"]
    assert read_identity(pki / "C1" / "cert.pem", pki / "ca" / "ca.pem") == ("C1", "courier")
    assert TlsIdentity.load(pki / "alice").role == "operator"


def test_a_rogue_ca_certificate_is_refused(pki, rogue):
    with pytest.raises(CertificateError, match=r"not issued by the factory CA|does not verify"):
        read_identity(rogue / "C1" / "cert.pem", pki / "ca" / "ca.pem")


def test_issue_refuses_bad_names_role_changes_and_a_second_ca(pki, tmp_path):
    with pytest.raises(InputError, match="already issued as a courier"):
        issue(pki, "C1", "viewer")
    with pytest.raises(InputError, match="must not contain"):
        issue(pki, "a/b", "courier")
    with pytest.raises(InputError, match="already exists"):
        init_ca(pki)
    with pytest.raises(InputError, match="pki init"):
        issue(tmp_path, "C9", "courier")
    assert ensure_identity(pki, "C2", "courier") == pki / "C2"  # present: not issued again


def test_force_tokens_verify_only_for_an_operator_of_this_ca_factory_and_courier(pki, rogue):
    authority = ForceAuthority.from_file(pki / "ca" / "ca.pem", "f")
    token = sign_force(pki / "alice", "f", "C2", 3)
    assert authority.check_force(token, "C2") == ("alice", 3)
    with pytest.raises(CertificateError, match="not of 'C1'"):
        authority.check_force(token, "C1")
    with pytest.raises(CertificateError, match="not of 'C2' in 'g'"):
        ForceAuthority.from_file(pki / "ca" / "ca.pem", "g").check_force(token, "C2")
    with pytest.raises(CertificateError, match=r"not issued by the factory CA|does not verify"):
        authority.check_force(sign_force(rogue / "alice", "f", "C2", 3), "C2")
    with pytest.raises(CertificateError, match="not operator"):
        sign_force(pki / "C1", "f", "C2", 3)
    with pytest.raises(CertificateError, match="no operator authorization"):
        authority.check_force("", "C2")
    cert, _claim, sig = token.split(".")
    other = sign_force(pki / "alice", "f", "C1", 3).split(".")[1]
    with pytest.raises(CertificateError, match="does not verify"):
        authority.check_force(f"{cert}.{other}.{sig}", "C1")  # a claim the signature does not cover


def test_tls_sessions_refuse_plain_endpoints_unless_allowed(pki):
    tls = TlsSession(TlsIdentity.load(pki / "C1"), "f", ("C1", "C2"))
    with pytest.raises(TlsError, match="--allow-plain"):
        SessionSettings(listen=("tcp/127.0.0.1:7447",), tls=tls)
    plain = TlsSession(TlsIdentity.load(pki / "C1", allow_plain=True), "f")
    SessionSettings(listen=("tcp/127.0.0.1:7447",), tls=plain)
    entries = session_entries(tls)
    assert entries["transport/link/tls/enable_mtls"] is True
    assert entries["transport/link/tls/connect_certificate"] == str(pki / "C1" / "cert.pem")
    with pytest.raises(TlsError, match="certificate of courier 'C1', but this process is courier 'C2'"):
        TlsIdentity.load(pki / "C1").expect("C2", "courier")
    with pytest.raises(TlsError, match="missing"):
        TlsIdentity.load(pki / "ca")


def test_access_control_lets_a_courier_put_only_under_its_own_name():
    acl = access_control("f", {"C1": "courier", "op": "operator", "v": "viewer"}, ["C2"])
    assert acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["put:C1"]["key_exprs"] == ["minifab/f/proto/to/*/from/C1", "minifab/f/proto/all/from/C1",
                                            "minifab/f/telemetry/C1"]
    policies = {p["id"]: p for p in acl["policies"]}
    puts = {pid: [r for r in p["rules"] if "put" in rules[r]["messages"] and rules[r]["flows"] == ["ingress"]]
            for pid, p in policies.items()}
    assert puts == {"policy:C1": ["put:C1"], "policy:C2": ["put:C2"], "policy:op": [], "policy:v": []}
    force = [pid for pid, p in policies.items() if "operator-force-release" in p["rules"]]
    assert force == ["policy:op"]


def test_pki_cli_writes_folders_and_refuses_bad_input_in_one_line(tmp_path):
    def minifab(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "minifab.agents", "pki", *args], capture_output=True,
                              text=True, timeout=60, check=False)

    assert minifab("init", str(tmp_path / "p")).returncode == 0
    done = minifab("issue", str(tmp_path / "p"), "--courier", "C1,C2", "--viewer", "view")
    assert done.returncode == 0, done.stderr
    assert "issued courier C2" in done.stdout and (tmp_path / "p" / "view" / "cert.pem").is_file()
    bad = minifab("issue", str(tmp_path / "p"))
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "name at least one identity" in bad.stderr
