"""The live monitor over a real Zenoh session on 127.0.0.1 (multicast scouting off)."""

from __future__ import annotations

import asyncio
import json
import os
import queue
import signal
import subprocess
import sys
import threading

import pytest
import zenoh

from minifab.agents.monitor.auditor import Auditor
from minifab.agents.monitor.live import LiveMonitor, monitor_settings
from minifab.agents.recording import encode
from minifab.protocol.zenoh_config import SessionSettings, build_config, free_ports, loopback_endpoint

pytestmark = pytest.mark.integration
FACTORY = "livetest"


async def matched(publisher: zenoh.Publisher, timeout: float = 10.0) -> None:
    """Wait until the publisher sees a matching subscriber (the monitor), via Zenoh's matching listener."""
    loop = asyncio.get_running_loop()
    event = asyncio.Event()

    def on_status(status) -> None:
        if status.matching:
            loop.call_soon_threadsafe(event.set)

    listener = publisher.declare_matching_listener(on_status)
    try:
        if not publisher.matching_status.matching:
            await asyncio.wait_for(event.wait(), timeout)
    finally:
        listener.undeclare()


def open_publisher_session(port: int) -> zenoh.Session:
    return zenoh.open(build_config(SessionSettings(connect=(loopback_endpoint(port),))))


async def test_live_monitor_audits_records_published_over_zenoh(geometry, synth):
    (port,) = free_ports(1)
    auditor = Auditor(geometry)
    live = LiveMonitor(FACTORY, auditor, monitor_settings(listen=(loopback_endpoint(port),)), reorder_window=0.05)
    assert live.settings.multicast_scouting is False
    live.open()
    session = open_publisher_session(port)
    try:
        records = synth.synthesise(synth.clean_scripts(), 1.0)
        publishers = {name: session.declare_publisher(f"minifab/{FACTORY}/telemetry/{name}") for name in ("C1", "C2")}
        for publisher in publishers.values():
            await matched(publisher)
        for record in records[1:]:
            publishers[record.courier].put(encode(record))
        publishers["C1"].put(b"not json")
        publishers["C2"].put(encode(synth.State(0.5, "C1", (0, 0, 0), (0,), "v", None, ())))  # wrong key
        assert await live.wait_for(lambda m: m.stats.fed >= len(records) - 1 and m.stats.invalid == 2, 20.0)
    finally:
        session.close()
        live.close()
    summary = live.summary()
    assert summary["records"] == len(records) - 1
    assert summary["clean"] and summary["missions_completed"] == 2
    assert summary["acquire_latency_ms"]["count"] == 4
    assert summary["live"]["invalid"] == 2 and summary["live"]["late"] == 0
    assert "not valid JSON" in summary["live"]["invalid_examples"][0]


def _reader(stream, lines: queue.Queue) -> None:
    for line in stream:
        lines.put(line)
    lines.put(None)


def _wait_line(lines: queue.Queue, predicate, timeout: float) -> str:
    """Next stdout line of the process satisfying predicate (blocking with a timeout, no sleeps)."""
    import time

    deadline = time.monotonic() + timeout
    while True:
        line = lines.get(timeout=max(0.01, deadline - time.monotonic()))
        if line is None:
            raise AssertionError("the monitor exited early")
        if predicate(line):
            return line


async def test_monitor_process_reports_and_stops_cleanly_on_sigterm(synth, tmp_path):
    (port,) = free_ports(1)
    out = tmp_path / "summary.json"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    process = subprocess.Popen(
        [sys.executable, "-m", "minifab.agents", "monitor", "--factory", FACTORY, "--layout", str(synth.LAYOUT),
         "--listen", loopback_endpoint(port), "--json", str(out), "--progress", "0.2", "--reorder-window", "0.05"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=_reader, args=(process.stdout, lines), daemon=True).start()
    try:
        session = open_publisher_session(port)
        try:
            publisher = session.declare_publisher(f"minifab/{FACTORY}/telemetry/C1")
            await matched(publisher, 30.0)
            c1 = synth.Script("C1", [(0.5, 0.15, 0.15), (1.5, 0.8, 0.15)]).acquire("sw", 0.0, 0.001)
            records = synth.courier_records(c1, 1.5)
            for record in records:
                publisher.put(encode(record))
            line = await asyncio.to_thread(_wait_line, lines, lambda s: f"records={len(records)} " in s, 30.0)
            assert "area_violations=1" in line
        finally:
            session.close()
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=30) == 1  # it saw a violation
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    summary = json.loads(out.read_text())
    assert summary["area_violations"] == 1 and summary["records"] == len(records)
    assert summary["live"]["factory"] == FACTORY
    assert process.stderr.read() == ""


async def test_reorder_buffer_keeps_the_timeline_causal(geometry, synth):
    """A grant that overtakes the release it depends on (different couriers) is put back after it."""
    live = LiveMonitor(FACTORY, Auditor(geometry), reorder_window=0.1)
    live._loop = asyncio.get_running_loop()  # no session: drive the loop-side receiver directly
    key = f"minifab/{FACTORY}/telemetry/"
    sequence = [synth.Reservation("grant", 0.0, "C1", "sw"), synth.Reservation("release", 1.0, "C1", "sw"),
                synth.Reservation("grant", 1.01, "C2", "sw"), synth.Reservation("grant", 0.95, "C2", "nw")]
    arrival = [sequence[0], sequence[2], sequence[1], sequence[3]]  # C2's grant arrives first
    for record in arrival:
        live._receive(key + record.courier, encode(record))
    assert await live.wait_for(lambda m: m.stats.fed == 4, 5.0)  # fed by the idle flush
    summary = live.summary()
    assert summary["reservation_overlaps"] == 0 and summary["live"]["late"] == 0
    live._receive(key + "C1", encode(synth.Reservation("grant", 0.2, "C1", "nw")))  # older than the window
    assert live.stats.late == 1
    live.close()
