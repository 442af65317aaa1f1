from __future__ import annotations

import contextlib
import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from minifab.protocol.errors import ProtocolError
from minifab.protocol.messages import (
    MAX_MESSAGE_BYTES,
    MESSAGE_TYPES,
    VERSION,
    Blocker,
    ForceAck,
    ForceRelease,
    Grant,
    Held,
    Inquire,
    MalformedMessage,
    OccupancyView,
    Probe,
    Queued,
    Release,
    ReleaseAck,
    Relinquish,
    Request,
    Sync,
    SyncState,
    decode,
    encode,
    request_id,
)

IDS = st.text(st.characters(categories=("L", "N", "P", "S"), exclude_characters="#"), min_size=1, max_size=12)
INTS = st.integers(0, 2**53 - 1)
AREAS = st.frozensets(st.text(st.characters(min_codepoint=33, max_codepoint=126), min_size=1, max_size=8), max_size=6)


@st.composite
def rids(draw, owner=None):
    return request_id(owner if owner is not None else draw(IDS), draw(INTS))


@st.composite
def paths(draw, first=None):
    entries = []
    for courier in ([first] if first else []) + draw(st.lists(IDS, max_size=4)):
        entries.append(Blocker(courier, draw(rids(courier)), draw(INTS)))
    return tuple(entries)


@st.composite
def messages(draw):
    sender = draw(IDS)
    lc = draw(INTS)
    kind = draw(st.sampled_from(MESSAGE_TYPES))
    if kind is Request:
        return Request(sender, lc, draw(INTS), draw(INTS), draw(INTS), draw(AREAS), draw(INTS))
    if kind in (Grant, Inquire):
        return kind(sender, lc, draw(rids()), draw(INTS))
    if kind is Held:
        return Held(sender, lc, draw(rids(sender)), draw(INTS))
    if kind is Queued:
        return Queued(sender, lc, draw(rids()), draw(paths()))
    if kind is Relinquish:
        return Relinquish(sender, lc, draw(INTS), draw(rids(sender)), draw(INTS))
    if kind is Release:
        return Release(sender, lc, draw(INTS), draw(rids(sender)), draw(AREAS), draw(INTS))
    if kind is ReleaseAck:
        return ReleaseAck(sender, lc, draw(rids()), draw(AREAS))
    if kind is Probe:
        initiator = draw(IDS)
        via = draw(rids(draw(IDS.filter(lambda c: c != sender))))
        return Probe(sender, lc, initiator, draw(paths(initiator)), via)
    if kind is Sync:
        return Sync(sender, lc, draw(INTS), draw(st.integers(0, 1)), draw(INTS))
    if kind is SyncState:
        entries = st.lists(st.tuples(rids(), INTS, AREAS), max_size=3, unique_by=lambda e: e[0])
        return SyncState(
            sender, lc, draw(INTS), draw(INTS), draw(INTS), draw(INTS), tuple(draw(entries)), tuple(draw(entries)),
            tuple(draw(entries)), tuple(draw(entries)),
            tuple(draw(st.lists(st.tuples(IDS, INTS), max_size=3))),
        )
    if kind is OccupancyView:
        entries = draw(st.lists(st.tuples(rids(), INTS, AREAS), max_size=6, unique_by=lambda e: e[0]))
        cut = draw(st.integers(0, len(entries)))  # a request is granted or waiting at one voter, never both
        done = draw(st.lists(rids(), max_size=4, unique=True).filter(lambda d: not {e[0] for e in entries} & set(d)))
        return OccupancyView(sender, lc, draw(INTS), draw(INTS), tuple(entries[:cut]), tuple(entries[cut:]),
                             tuple(done))
    return kind(sender, lc, draw(IDS), draw(IDS))


@given(messages())
def test_every_message_round_trips(message) -> None:
    data = encode(message)
    assert decode(data) == message
    assert decode(data, sender=message.sender) == message
    assert json.loads(data)["v"] == VERSION


@given(messages(), IDS)
def test_sender_field_must_match_transport_sender(message, other) -> None:
    if other == message.sender:
        return
    with pytest.raises(MalformedMessage, match="claims sender"):
        decode(encode(message), sender=other)


@given(st.binary(max_size=300))
def test_arbitrary_bytes_only_ever_raise_malformed(data) -> None:
    with contextlib.suppress(MalformedMessage):
        decode(data)


@given(messages(), st.data())
def test_mutated_fields_decode_or_raise_malformed(message, data) -> None:
    obj = json.loads(encode(message))
    key = data.draw(st.sampled_from(sorted(obj)))
    obj[key] = data.draw(
        st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.floats(), st.text(max_size=3), st.lists(INTS))
    )
    raw = json.dumps(obj).encode()
    try:
        decoded = decode(raw)
    except MalformedMessage:
        return
    assert type(decoded) in MESSAGE_TYPES


def _raw(**changes) -> bytes:
    obj = json.loads(encode(Grant("x", 1, "y#3", 7)))
    obj.update(changes)
    return json.dumps(obj).encode()


@pytest.mark.parametrize(
    ("data", "why"),
    [
        (b"", "not UTF-8 JSON"),
        (b"\xff\xfe", "not UTF-8 JSON"),
        (b"[1, 2]", "not a JSON object"),
        (_raw(v=1), "unknown protocol version"),  # version 1: Grant and Queued without "inc"
        (_raw(v=2), "unknown protocol version"),  # the previous version: Grant and Sync without "b"
        (_raw(v=3), "unknown protocol version"),  # the previous version: SyncState without "b"
        (_raw(v=5), "unknown protocol version"),
        (_raw(v=True), "unknown protocol version"),
        (_raw(t="launch"), "unknown message type"),
        (_raw(extra=1), "unexpected keys"),
        (_raw(grant=True), "expected an integer"),
        (_raw(grant=-1), "expected an integer"),
        (_raw(grant=1.5), "expected an integer"),
        (_raw(grant=2**60), "expected an integer"),
        (_raw(rid="y-3"), "is not '<courier>#<seq>'"),
        (_raw(rid="y#03"), "is not '<courier>#<seq>'"),
        (_raw(s=""), "expected an id"),
        (_raw(s="a\nb"), "expected an id"),
        (b'{"v":1,"v":1,"t":"grant","s":"x","c":1,"rid":"y#3","grant":7}', "duplicate key"),
        (b'{"v":1,"t":"grant","s":"x","c":NaN,"rid":"y#3","grant":7}', "non-finite"),
        (b" " * (MAX_MESSAGE_BYTES + 1), "exceeds"),
    ],
)
def test_malformed_examples(data: bytes, why: str) -> None:
    with pytest.raises(MalformedMessage, match=why):
        decode(data)
    assert issubclass(MalformedMessage, ProtocolError)


def test_forged_looking_messages() -> None:
    release = json.loads(encode(Release("x", 1, 1, "x#0", frozenset(), 0)))
    release["rid"] = "y#0"  # releasing somebody else's request
    with pytest.raises(MalformedMessage, match="another courier"):
        decode(json.dumps(release).encode())
    probe = json.loads(encode(Probe("x", 1, "a", (Blocker("a", "a#1", 3),), "b#2")))
    probe["path"] = [["b", "b#1", 3]]
    with pytest.raises(MalformedMessage, match="initiator"):
        decode(json.dumps(probe).encode())
    probe["path"] = [["a", "b#1", 3]]
    with pytest.raises(MalformedMessage, match="does not belong"):
        decode(json.dumps(probe).encode())
    probe["path"], probe["via"] = [["a", "a#1", 3]], "x#4"
    with pytest.raises(MalformedMessage, match="own request"):
        decode(json.dumps(probe).encode(), sender="x")
    areas = json.loads(encode(Request("x", 1, 1, 0, 1, frozenset({"a"}), 0)))
    areas["areas"] = ["a", "a"]
    with pytest.raises(MalformedMessage, match="repeated"):
        decode(json.dumps(areas).encode())


def test_encode_refuses_oversize() -> None:
    huge = frozenset(f"area-{i:06d}" + "x" * 100 for i in range(1000))
    with pytest.raises(MalformedMessage, match="exceeds"):
        encode(Request("x", 1, 1, 0, 1, huge, 0))


def test_wire_form_is_compact_and_versioned() -> None:
    data = encode(ForceRelease("op", 3, "c1", "op.1.1"))
    assert data == b'{"v":4,"t":"force","s":"op","c":3,"courier":"c1","op":"op.1.1"}'
    assert decode(encode(ForceAck("c1", 0, "c1", "op.1.1"))).op == "op.1.1"
