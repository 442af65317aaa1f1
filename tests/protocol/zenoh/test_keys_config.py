"""Key expressions and session configuration."""

from __future__ import annotations

import json

import pytest

from minifab.protocol.keys import FactoryKeys, KeyNameError, check_name
from minifab.protocol.zenoh_config import (
    EndpointError,
    SessionSettings,
    build_config,
    loopback_mesh,
    parse_endpoints,
)


def test_keys_are_under_the_factory_and_carry_the_sender():
    keys = FactoryKeys("fab1")
    assert keys.directed("b", "a") == "minifab/fab1/proto/to/b/from/a"
    assert keys.broadcast("a") == "minifab/fab1/proto/all/from/a"
    assert keys.inbox("b") == "minifab/fab1/proto/to/b/from/*"
    assert keys.alive("a") == "minifab/fab1/alive/a"
    assert keys.reservations("a") == "minifab/fab1/reservations/a"
    assert keys.telemetry("c7") == "minifab/fab1/telemetry/c7"
    assert keys.force_release("n2") == "minifab/fab1/admin/force-release/n2"
    assert keys.sender_of(keys.directed("b", "a")) == "a"
    assert keys.sender_of(keys.broadcast("z")) == "z"
    assert keys.sender_of("minifab/other/proto/all/from/z") is None
    assert keys.sender_of("minifab/fab1/proto/all/from/z/extra") is None
    assert keys.node_of_alive("minifab/fab1/alive/q") == "q"


@pytest.mark.parametrize("bad", ["", "a*", "a/b", "$x", "a#", "what?", "a b"])
def test_bad_names_are_refused_with_the_rule(bad):
    with pytest.raises(KeyNameError, match="must"):
        check_name(bad, "node")
    with pytest.raises(KeyNameError, match="factory"):
        FactoryKeys(bad)


def test_loopback_mesh_config_lists_every_other_peer_and_turns_multicast_off():
    settings = loopback_mesh([7001, 7002, 7003], 1)
    assert settings.listen == ("tcp/127.0.0.1:7002",)
    assert settings.connect == ("tcp/127.0.0.1:7001", "tcp/127.0.0.1:7003")
    config = build_config(settings)
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("connect/endpoints")) == list(settings.connect)


def test_bad_endpoints_are_refused():
    with pytest.raises(EndpointError, match="PROTOCOL/ADDRESS"):
        SessionSettings(connect=("127.0.0.1:7447",))
    with pytest.raises(EndpointError, match="--connect"):
        parse_endpoints(["tcp/127.0.0.1:1,nonsense"], "--connect")
    assert parse_endpoints(["tcp/127.0.0.1:1,tcp/127.0.0.1:2"], "x") == ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2")


def test_free_ports_lie_outside_the_ephemeral_range_and_are_free(tmp_path):
    """Listening ports are never drawn from the range outgoing connections take their own ports from."""
    import random

    from minifab.protocol.zenoh_config import ephemeral_port_range, free_ports, port_is_free

    low, high = ephemeral_port_range()
    ports = free_ports(12, rng=random.Random(5))
    assert len(set(ports)) == 12
    assert all(not low <= p <= high and p >= 10000 and port_is_free(p) for p in ports)
    odd = tmp_path / "range"
    odd.write_text("garbage\n")
    assert ephemeral_port_range(odd) == (32768, 60999)
    odd.write_text("40000\t50000\n")
    assert ephemeral_port_range(odd) == (40000, 50000)
