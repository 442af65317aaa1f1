"""Fixtures of the multi-host tests: Linux network namespaces as "hosts" (veth pairs, addresses 10.77.x.y/24 chosen
here), removed in a finalizer even when a test fails; skipped with the reason where namespaces cannot be made."""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import pytest


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=check)


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be used here (None: they can)."""
    if shutil.which("ip") is None:
        return "the `ip` tool (iproute2) is not installed"
    if os.geteuid() != 0:
        return "creating network namespaces needs root (run the tests as root, or in CI)"
    probe = f"mfprobe{os.getpid() % 100000}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"`ip netns add` failed: {made.stderr.strip() or made.returncode}"
    _ip("netns", "del", probe, check=False)
    return None


@dataclass
class Hosts:
    """Network namespaces standing for hosts, joined by veth links; `cut`/`heal` take a link down and up."""

    prefix: str
    namespaces: list[str] = field(default_factory=list)
    links: dict[str, tuple[str, str]] = field(default_factory=dict)  # link name → (namespace, interface) of one end

    def ns(self, name: str) -> str:
        return f"{self.prefix}{name}"

    def add(self, name: str) -> str:
        ns = self.ns(name)
        _ip("netns", "add", ns)
        self.namespaces.append(ns)
        _ip("-n", ns, "link", "set", "lo", "up")
        return ns

    def link(self, a: str, address_a: str, b: str, address_b: str) -> str:
        """A veth pair between hosts ``a`` and ``b`` with these ``x.y.z.w/24`` addresses; its name ``a-b``."""
        ifa, ifb = f"{self.prefix}{a}{b}", f"{self.prefix}{b}{a}"
        _ip("link", "add", ifa, "type", "veth", "peer", "name", ifb)
        _ip("link", "set", ifa, "netns", self.ns(a))
        _ip("link", "set", ifb, "netns", self.ns(b))
        for host, iface, address in ((a, ifa, address_a), (b, ifb, address_b)):
            _ip("-n", self.ns(host), "addr", "add", address, "dev", iface)
            _ip("-n", self.ns(host), "link", "set", iface, "up")
        self.links[f"{a}-{b}"] = (self.ns(a), ifa)
        return f"{a}-{b}"

    def iface(self, a: str, b: str) -> str:
        """The interface of host ``a`` on its link to ``b``."""
        return f"{self.prefix}{a}{b}"

    def cut(self, link: str) -> None:
        ns, iface = self.links[link]
        _ip("-n", ns, "link", "set", iface, "down")

    def heal(self, link: str) -> None:
        ns, iface = self.links[link]
        _ip("-n", ns, "link", "set", iface, "up")

    def run_in(self, name: str, cmd: Sequence[str]) -> list[str]:
        """``cmd`` run on host ``name`` (inside its namespace)."""
        return ["ip", "netns", "exec", self.ns(name), *cmd]

    def routes_to(self, a: str, address: str) -> bool:
        """Whether host ``a`` has a route to ``address`` at all (`ip route get`)."""
        return subprocess.run(["ip", "-n", self.ns(a), "route", "get", address], capture_output=True, timeout=10,
                              check=False).returncode == 0

    def remove(self) -> None:
        for ns in reversed(self.namespaces):
            _ip("netns", "del", ns, check=False)  # its veth ends go with it
        self.namespaces.clear()


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    """Empty `Hosts` (namespaces named ``mf<pid>...``), every namespace deleted at teardown, even on failure."""
    reason = netns_unavailable()
    if reason is not None:
        pytest.skip(f"multi-host test needs Linux network namespaces: {reason}")
    made = Hosts(prefix=f"mf{os.getpid() % 1000}")
    try:
        yield made
    finally:
        made.remove()
