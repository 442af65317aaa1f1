"""A real run of courier agents (`minifab run` style launcher, mutual TLS from a factory PKI folder) next to an
attacker holding a legitimate courier's certificate: its forgeries under the other couriers' names change nothing,
every mission is done and the audit of the merged recordings is clean."""

from __future__ import annotations

import threading

import pytest
import zenoh

from minifab.agents.pki.authority import init_ca
from minifab.agents.runtime.launcher import Fleet, FleetSpec
from minifab.layouts.loader import bundled_layout
from minifab.protocol.keys import FactoryKeys
from minifab.protocol.messages import Grant, Release, encode
from minifab.protocol.tls import TlsIdentity, TlsSession
from minifab.protocol.zenoh_config import SessionSettings, build_config

pytestmark = [pytest.mark.integration, pytest.mark.slow]

STARTS = {"C1": "nw", "C2": "ne", "C3": "e1"}
MISSIONS = {"C1": ["ne"], "C2": ["e1"], "C3": ["nw"]}


def test_a_tls_run_next_to_a_courier_forging_for_the_others_is_clean(tmp_path):
    pki = tmp_path / "pki"
    init_ca(pki, "f")
    spec = FleetSpec(layout=bundled_layout("grid"), couriers=3, ids=list(STARTS), workdir=tmp_path / "run",
                     seed=None, missions=MISSIONS, starts=STARTS, monitor=False, tls=pki)
    fleet = Fleet(spec)
    assert all(e.startswith("tls/") for e in fleet.endpoints)
    keys = FactoryKeys(fleet.factory)
    stop = threading.Event()
    sent = [0]
    try:
        fleet.start()
        config = build_config(SessionSettings(connect=tuple(fleet.endpoints[:3]),
                                              tls=TlsSession(TlsIdentity.load(pki / "C1"), fleet.factory)))
        config.insert_json5("access_control/enabled", "false")  # the attacker's own session checks nothing
        attacker = zenoh.open(config)

        def forge() -> None:
            k = 0
            while not stop.is_set():
                k += 1
                for victim, name in (("C2", "C3"), ("C3", "C2"), ("C1", "C2")):
                    attacker.put(keys.directed(victim, name), encode(Grant(name, 100 + k, f"{victim}#{k % 6}", k, 1)))
                    attacker.put(keys.broadcast(name), encode(Release(name, 100 + k, 1, f"{name}#{k % 6}",
                                                                      frozenset(), 0)))
                    sent[0] += 2
                stop.wait(0.005)  # pacing of the flood, not a synchronisation

        thread = threading.Thread(target=forge, daemon=True)
        thread.start()
        fleet.go(timeout=120)
        fleet.wait_for(lambda: all(fleet.missions_done(c) >= 1 for c in STARTS), 120, "every mission")
        stop.set()
        thread.join(10)
        attacker.close()
        codes = fleet.stop()
    finally:
        stop.set()
        fleet.stop()
    assert sent[0] > 0 and all(code == 0 for code in codes.values()), codes
    summary = fleet.merged_audit()
    assert (summary["collisions"], summary["area_violations"], summary["reservation_overlaps"]) == (0, 0, 0)
    assert summary["missions_completed"] == 3
