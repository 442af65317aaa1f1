"""The live monitor's progress lines: one line per change, never the same line again while nothing arrives (the
start-up of a factory printed ``monitor demo: t= 0.00s records=0 ...`` a dozen times)."""

from __future__ import annotations

import asyncio

import pytest

from minifab.agents.monitor.auditor import Auditor
from minifab.agents.monitor.live import LiveMonitor, monitor_settings
from minifab.protocol.zenoh_config import free_ports, loopback_endpoint

pytestmark = pytest.mark.integration


async def test_no_repeated_progress_line_while_nothing_arrives(geometry):
    (port,) = free_ports(1)
    lines: list[str] = []
    live = LiveMonitor("quiet", Auditor(geometry), monitor_settings(listen=(loopback_endpoint(port),)),
                       progress=lines.append, progress_period=0.02)
    await live.run(asyncio.Event(), duration=0.5)  # ~25 progress periods with no telemetry at all
    assert lines[0] == "monitor quiet: subscribed to minifab/quiet/telemetry/**"
    assert len(lines) == 2 and lines[1].startswith("monitor quiet: t=    0.00s records=0 ")
