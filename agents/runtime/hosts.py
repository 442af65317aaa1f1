"""A factory spread over several hosts: the hosts file of `minifab up/run --hosts` (docs/deployment.md, "Hosts").

A TOML file with one table per host::

    [hosts.a]
    address = "10.77.1.2"              # this host's processes listen here
    couriers = ["C1", "C2"]
    router = "tcp/10.77.1.2:7447"      # optional: this host's router (its processes connect to it)
    router_connect = ["tcp/10.77.0.1:7447"]  # optional: what that router connects to (default: the others')
    monitor = true                     # optional: the monitor runs here (default: the first host)

Every courier of the fleet is on exactly one host. A process on a host with a router connects to its router and to
the other processes of its own host; on a host without one, to every other process (the hosts then reach each
other directly). The launcher prints each host's command lines; the operator runs them there.
"""

from __future__ import annotations

import sys
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from minifab.agents.errors import InputError
from minifab.protocol.keys import KeyNameError, check_name
from minifab.protocol.zenoh_config import EndpointError, check_endpoint

__all__ = ["MONITOR", "HostEntry", "HostsPlan", "host_lines", "load_hosts", "parse_hosts", "router_identities"]

#: The launcher's name of the monitor process.
MONITOR = "monitor"
_KEYS = {"address", "couriers", "router", "router_connect", "monitor"}


@dataclass(frozen=True)
class HostEntry:
    """One host: its address, its couriers, its router's endpoints (none: no router there)."""

    name: str
    address: str
    couriers: tuple[str, ...]
    router: tuple[str, ...] = ()
    router_connect: tuple[str, ...] | None = None  # None: every other host's router
    monitor: bool = False


@dataclass(frozen=True)
class HostsPlan:
    """Which host runs what, and who connects to whom."""

    hosts: tuple[HostEntry, ...]
    source: str = "hosts file"

    def host_of(self, name: str) -> HostEntry:
        """The host of a courier, or of the monitor (``MONITOR``)."""
        if name == MONITOR:
            return next((h for h in self.hosts if h.monitor), self.hosts[0])
        return next(h for h in self.hosts if name in h.couriers)

    def names_on(self, host: HostEntry, names: Sequence[str]) -> list[str]:
        """The processes of ``names`` (couriers and ``MONITOR``) that run on ``host``, in order."""
        return [n for n in names if self.host_of(n).name == host.name]

    def connect_for(self, name: str, endpoints: Mapping[str, str]) -> list[str]:
        """The ``--connect`` of process ``name``, given every process's listen endpoint."""
        host = self.host_of(name)
        if host.router:
            same = [endpoints[n] for n in self.names_on(host, list(endpoints)) if n != name]
            return [*host.router, *same]
        return [e for n, e in endpoints.items() if n != name]

    def router_connect(self, host: HostEntry) -> list[str]:
        """What ``host``'s router connects to (its ``router_connect``, else every other host's router)."""
        if host.router_connect is not None:
            return list(host.router_connect)
        return [e for h in self.hosts if h.name != host.name for e in h.router]


def load_hosts(path: str | Path, couriers: Sequence[str]) -> HostsPlan:
    """The checked hosts file ``path`` for a fleet of ``couriers`` (InputError naming the file and the entry)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as error:
        raise InputError(f"--hosts {path}: cannot read it ({error.strerror or error})") from None
    except tomllib.TOMLDecodeError as error:
        raise InputError(f"--hosts {path}: not valid TOML ({error})") from None
    return parse_hosts(data, couriers, str(path))


def parse_hosts(data: Mapping[str, Any], couriers: Sequence[str], source: str = "hosts file") -> HostsPlan:
    """`load_hosts` on parsed TOML."""
    def bad(where: str, problem: str) -> InputError:
        return InputError(f"{source}: {where}: {problem}")

    table = data.get("hosts")
    if not isinstance(table, dict) or not table:
        raise bad("[hosts]", "needs one table [hosts.NAME] per host (address, couriers, optional router)")
    unknown_top = sorted(set(data) - {"hosts"})
    if unknown_top:
        raise bad(unknown_top[0], "unknown key (only [hosts.NAME] tables)")
    hosts: list[HostEntry] = []
    placed: dict[str, str] = {}
    for name, entry in table.items():
        where = f"[hosts.{name}]"
        try:
            check_name(name, where)
        except KeyNameError as error:
            raise bad(where, str(error)) from None
        if not isinstance(entry, dict):
            raise bad(where, "must be a table")
        unknown = sorted(set(entry) - _KEYS)
        if unknown:
            raise bad(f"{where} {unknown[0]}", f"unknown key (known: {', '.join(sorted(_KEYS))})")
        address = entry.get("address")
        if not isinstance(address, str) or not address.strip() or any(c in address for c in "/ "):
            raise bad(f"{where} address", "must be the host's address, e.g. \"10.0.0.5\"")
        names = entry.get("couriers", [])
        if not isinstance(names, list) or not all(isinstance(c, str) for c in names):
            raise bad(f"{where} couriers", "must be a list of courier ids, e.g. [\"C1\", \"C2\"]")
        for cid in names:
            if cid not in couriers:
                raise bad(f"{where} couriers", f"{cid!r} is not a courier of this fleet ({', '.join(couriers)})")
            if cid in placed:
                raise bad(f"{where} couriers", f"{cid!r} is already on host {placed[cid]!r}")
            placed[cid] = name
        router = _endpoints(entry.get("router", []), f"{where} router", bad)
        connect = entry.get("router_connect")
        router_connect = None if connect is None else _endpoints(connect, f"{where} router_connect", bad)
        if router_connect is not None and not router:
            raise bad(f"{where} router_connect", "only with a router on this host (router = \"tcp/ADDRESS:PORT\")")
        monitor = entry.get("monitor", False)
        if not isinstance(monitor, bool):
            raise bad(f"{where} monitor", "must be true or false")
        hosts.append(HostEntry(name, address.strip(), tuple(names), router, router_connect, monitor))
    missing = [c for c in couriers if c not in placed]
    if missing:
        raise bad("[hosts]", f"courier(s) {', '.join(missing)} on no host: list each in one host's couriers")
    if sum(h.monitor for h in hosts) > 1:
        raise bad("monitor", "true on more than one host")
    return HostsPlan(tuple(hosts), source)


def _endpoints(value: Any, where: str, bad: Any) -> tuple[str, ...]:
    values = [value] if isinstance(value, str) else value
    if not isinstance(values, list) or not all(isinstance(v, str) for v in values):
        raise bad(where, "must be an endpoint or a list of them, e.g. \"tcp/10.0.0.5:7447\"")
    try:
        return tuple(check_endpoint(v, where) for v in values)
    except EndpointError as error:
        raise bad(where, str(error)) from None


def router_identities(plan: HostsPlan) -> tuple[dict[str, str], dict[str, list[str]]]:
    """With TLS: (host name → its router's identity name ``router-<host>``, identity → the addresses its certificate
    must name: those of the router's endpoints)."""
    names = {h.name: f"router-{h.name}" for h in plan.hosts if h.router}
    addresses = {names[h.name]: sorted({e.split("/", 1)[1].rsplit(":", 1)[0].strip("[]") for e in h.router})
                 for h in plan.hosts if h.router}
    return names, addresses


def host_lines(plan: HostsPlan, commands: Mapping[str, Sequence[str]], factory: str,
               python: str = sys.executable, router_tls: Mapping[str, Path] | None = None) -> list[str]:
    """The lines `--print-commands` prints for a fleet on several hosts: per host a heading, then its router's and
    its processes' command lines (the launcher's start-gate flags left out: nothing launches them);
    ``router_tls``: each host's router identity folder (with ``--tls``)."""
    import shlex

    from minifab.agents.runtime.router import router_command

    lines: list[str] = []
    for host in plan.hosts:
        names = plan.names_on(host, list(commands))
        what = (["router"] if host.router else []) + names
        lines.append(f"# host {host.name} ({host.address}): {', '.join(what) or 'nothing'}")
        if host.router:
            cmd = router_command(host.router, plan.router_connect(host), factory=factory, python=python,
                                 tls=(router_tls or {}).get(host.name))
            lines.append(f"{host.name} router: {shlex.join(cmd)}")
        for name in names:
            cmd = [a for a in commands[name] if a not in ("--wait-go", "--stop-on-eof")]
            lines.append(f"{host.name} {name}: {shlex.join(cmd)}")
    return lines
