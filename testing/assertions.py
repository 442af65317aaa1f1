"""Assertion helpers on an audit summary (the `Auditor`'s, as `minifab audit` writes it): clean runs, throughput and
wait bounds. Failure messages name the couriers, areas and times involved, the recording, and a picture of the moment
of the first failure (`minifab.testing.picture`) drawn beside the recording."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

__all__ = ["CHECKS", "FactoryAuditError", "assert_clean", "assert_missions", "assert_throughput",
           "assert_waits_below", "describe_event", "first_time"]

#: The auditor's safety and liveness checks a clean run has none of (summary keys).
CHECKS = ("collisions", "area_violations", "reservation_overlaps", "stuck")
_NAMES = {"collisions": "collision", "area_violations": "area violation", "reservation_overlaps": "reservation overlap",
          "stuck": "stuck courier"}


class FactoryAuditError(AssertionError):
    """A run's audit broke an assertion; ``summary``, ``recording`` and ``picture`` (paths or None) are kept."""

    def __init__(self, message: str, summary: dict[str, Any], picture: Path | None = None) -> None:
        super().__init__(message)
        self.summary = summary
        self.recording = summary.get("recording")
        self.picture = picture


def _t(value: Any) -> str:
    return f"t = {float(value):.3f} s" if isinstance(value, int | float) else "t = ?"


def describe_event(check: str, event: dict[str, Any]) -> str:
    """One line for one offending event of ``check`` (an example of the summary's ``first_events``)."""
    if check == "collisions":
        who = " and ".join(event.get("couriers", ()))
        states = event.get("states", {})
        where = "; ".join(f"{c} in {s.get('area')} at ({s['x'][0]:.3f}, {s['x'][1]:.3f})" for c, s in states.items())
        return f"collision: {who} overlap by {event.get('overlap_m2', 0):.3g} m² at {_t(event.get('t'))} ({where})"
    if check == "area_violations":
        x = event.get("x", [float("nan")] * 3)
        held = ", ".join(event.get("held_by_grants", ())) or "nothing"
        return (f"area violation: {event.get('courier')} left the areas it holds ({held}) at {_t(event.get('t'))}: "
                f"footprint at ({x[0]:.3f}, {x[1]:.3f}, θ {x[2]:.3f}), active area {event.get('area')}")
    if check == "reservation_overlaps":
        other = event.get("conflicts_with", {})
        return (f"reservation overlap: {event.get('courier')} was granted {event.get('area')} at "
                f"{_t(event.get('t'))} while {other.get('courier')} held the conflicting area {other.get('area')}")
    if check == "stuck":
        held = ", ".join(event.get("held_by_grants", ())) or "nothing"
        return (f"stuck courier: {event.get('courier')}, on its mission to {event.get('mission_to')}, has not moved "
                f"since {_t(event.get('since'))} ({_t(event.get('t'))}, in {event.get('area')}, holding {held})")
    return f"{check}: {event}"


def first_time(summary: dict[str, Any], checks: Iterable[str] = CHECKS) -> tuple[float, set[str]] | None:
    """The earliest offending event of ``checks`` in ``summary``: its time and the couriers involved."""
    best: tuple[float, set[str]] | None = None
    for check in checks:
        for event in summary.get("first_events", {}).get(check, []):
            t = event.get("t")
            if not isinstance(t, int | float):
                continue
            couriers = set(event.get("couriers", ())) | ({event["courier"]} if event.get("courier") else set())
            other = event.get("conflicts_with", {}).get("courier")
            if other:
                couriers.add(other)
            if best is None or t < best[0]:
                best = (float(t), couriers)
    return best


def _picture(summary: dict[str, Any], checks: Iterable[str]) -> Path | None:
    recording, layout = summary.get("recording"), summary.get("layout")
    moment = first_time(summary, checks)
    if not recording or not layout or moment is None or not Path(recording).is_file():
        return None
    t, couriers = moment
    out = Path(recording).with_name(f"failure-t{t:.3f}.png")
    try:
        from minifab.testing.picture import moment_picture

        return moment_picture(recording, layout, t, out, couriers=couriers,
                              title=f"first failure at t = {t:.3f} s: {', '.join(sorted(couriers))}")
    except Exception as error:  # a picture is a help, never the verdict
        return Path(f"(no picture: {error})")


def _footer(summary: dict[str, Any], picture: Path | None) -> list[str]:
    lines = []
    if summary.get("recording"):
        lines.append(f"  recording: {summary['recording']}")
    if picture is not None:
        lines.append(f"  picture of the moment: {picture}")
    if summary.get("workdir"):
        lines.append(f"  run folder: {summary['workdir']} (agents' logs NAME.log, recordings NAME.jsonl)")
    return lines


def assert_clean(summary: dict[str, Any], *, expect: Iterable[str] = (), picture: bool = True) -> None:
    """No collisions, area violations, reservation overlaps or stuck couriers — except the checks named in
    ``expect``, which must have found something. `FactoryAuditError` listing every offending event otherwise."""
    __tracebackhide__ = True
    expect = set(expect)
    unknown = expect - set(CHECKS)
    if unknown:
        raise ValueError(f"expect={sorted(unknown)}: not a check of the auditor; the checks are {', '.join(CHECKS)}")
    failing = [c for c in CHECKS if summary.get(c) and c not in expect]
    missing = [c for c in CHECKS if c in expect and not summary.get(c)]
    if not failing and not missing:
        return
    where = f" of factory {summary['factory']}" if summary.get("factory") else ""
    counts = ", ".join(f"{summary[c]} {_NAMES[c]}{'s' if summary[c] != 1 else ''}" for c in failing)
    head = f"the audit{where} (layout {summary.get('layout')}) found {counts}" if failing else \
        f"the audit{where} (layout {summary.get('layout')}) found no {', '.join(_NAMES[c] for c in missing)}"
    lines = [head + (f"; expected {', '.join(_NAMES[c] for c in missing)}, found none" if failing and missing
                     else (" although the test expected some" if missing else ""))]
    for check in failing:
        events = summary.get("first_events", {}).get(check, [])
        lines += [f"  {describe_event(check, e)}" for e in events]
        if summary[check] > len(events):
            lines.append(f"  ... and {summary[check] - len(events)} more {_NAMES[check]} episodes")
    drawn = _picture(summary, failing) if picture and failing else None
    raise FactoryAuditError("\n".join(lines + _footer(summary, drawn)), summary, drawn)


def assert_missions(summary: dict[str, Any], at_least: int) -> None:
    """At least ``at_least`` missions completed."""
    __tracebackhide__ = True
    done = summary.get("missions_completed", 0)
    if done < at_least:
        per = {c: v.get("missions_completed") for c, v in summary.get("per_courier", {}).items()}
        raise FactoryAuditError(f"{done} missions completed, expected at least {at_least} (per courier: {per})\n"
                                + "\n".join(_footer(summary, None)), summary)


def assert_throughput(summary: dict[str, Any], at_least_per_min: float) -> None:
    """At least ``at_least_per_min`` missions per minute (the summary's ``throughput_per_min``)."""
    __tracebackhide__ = True
    rate = summary.get("throughput_per_min") or 0.0
    if rate < at_least_per_min:
        per = {c: v.get("missions_completed") for c, v in summary.get("per_courier", {}).items()}
        raise FactoryAuditError(
            f"throughput {rate:.3f} missions/min over {summary.get('duration_s')} s, expected at least "
            f"{at_least_per_min:g} (missions per courier: {per})\n" + "\n".join(_footer(summary, None)), summary)


def assert_waits_below(summary: dict[str, Any], seconds: float) -> None:
    """Every wait for a grant (request to grant or withdraw, or to the end of the run) is shorter than
    ``seconds``; the message names the courier, area and time of the longest."""
    __tracebackhide__ = True
    longest = summary.get("longest_wait_s") or 0.0
    if longest < seconds:
        return
    example = summary.get("longest_wait") or {}
    moment = example.get("requested_t")
    raise FactoryAuditError(
        f"longest wait {longest:.3f} s ≥ {seconds:g} s: {example.get('courier')} waited for area "
        f"{example.get('area')} from {_t(moment)}, ended by {example.get('ended_by')}\n"
        + "\n".join(_footer(summary, None)), summary)
