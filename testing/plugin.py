"""The pytest plugin of `minifab.testing` (entry point ``pytest11: minifab``, loaded by every pytest run once minifab
is installed; docs/testing.md).

Inert unless a test uses its fixtures: importing it imports pytest only; the factory machinery is imported when a
fixture is set up. It adds

* fixtures ``minifab_factory`` (a real factory: agent processes, real Zenoh on loopback), ``minifab_virtual_factory``
  (virtual time, in this process) and ``minifab_layout`` (the marker's layout file);
* markers ``minifab_layout(PATH_OR_NAME)`` (the test's layout: a file relative to the test's folder, or a bundled
  layout name) and ``minifab_expect(CHECK, ...)`` (auditor checks the test expects to fail);
* options ``--minifab-keep`` (keep every run folder, also of passing tests; failing tests always keep theirs) and
  ``--minifab-plant planar|ideal`` (the agents' simulated plant, default planar).

When a test body using a factory returns, the plugin stops the factory, audits the agents' recordings and fails
*the test* (not its teardown) with the auditor's findings unless they are the expected ones
(`minifab.testing.assertions.assert_clean`). When the body itself failed, the findings are added to its report.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

__all__ = ["minifab_factory", "minifab_layout", "minifab_virtual_factory", "pytest_addoption", "pytest_configure",
           "pytest_runtest_call"]

_HANDLES = pytest.StashKey[list]()


def pytest_addoption(parser: pytest.Parser) -> None:
    """``--minifab-keep``, ``--minifab-plant``."""
    group = parser.getgroup("minifab", "minifab factory tests (minifab.testing)")
    group.addoption("--minifab-keep", action="store_true", default=False,
                    help="keep the run folder of every factory test (failing tests always keep theirs)")
    group.addoption("--minifab-plant", choices=("planar", "ideal"), default="planar",
                    help="simulated plant of the couriers of minifab_factory (default: planar)")


def pytest_configure(config: pytest.Config) -> None:
    """Register the markers."""
    config.addinivalue_line("markers", "minifab_layout(path_or_name): the layout of the test's minifab factory "
                                       "(a file relative to the test's folder, or a bundled layout name)")
    config.addinivalue_line("markers", "minifab_expect(*checks): auditor checks (collisions, area_violations, "
                                       "reservation_overlaps, stuck) the test expects its factory to fail")


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Any:
    """After the test body: finish its factories; fail the test with their audit findings."""
    handles = item.stash.get(_HANDLES, [])
    try:
        result = yield
    except BaseException:
        for handle in handles:
            handle.failed = True
            _add_findings(item, handle)
        raise
    errors = []
    for handle in handles:
        try:
            handle.finish(check=True)
        except AssertionError as error:
            handle.failed = True
            errors.append(error)
        except BaseException:
            handle.failed = True
            raise
    if errors:
        pytest.fail("\n\n".join(str(e) for e in errors), pytrace=False)
    return result


def _add_findings(item: pytest.Item, handle: Any) -> None:
    try:
        handle.finish(check=True)
    except AssertionError as error:
        item.add_report_section("call", "minifab audit", str(error))
    except Exception as error:  # the body's failure is the one to report
        item.add_report_section("call", "minifab audit", f"could not audit the run: {error!r}")


def _marker_args(request: pytest.FixtureRequest) -> tuple[Any, list[str]]:
    layout = request.node.get_closest_marker("minifab_layout")
    if layout is not None and len(layout.args) != 1:
        raise pytest.UsageError(f"{request.node.nodeid}: @pytest.mark.minifab_layout takes one layout (a file or a "
                                f"bundled name), got {layout.args!r}")
    expected = [check for marker in request.node.iter_markers("minifab_expect") for check in marker.args]
    return (layout.args[0] if layout is not None else None), expected


def _handle(request: pytest.FixtureRequest, handle: Any) -> Iterator[Any]:
    handle.failed = False
    request.node.stash.setdefault(_HANDLES, []).append(handle)
    try:
        yield handle
    finally:
        try:
            handle.finish(check=False)  # stops whatever the call phase did not (e.g. a failing fixture)
        finally:
            handle.cleanup(failed=handle.failed)


@pytest.fixture
def minifab_layout(request: pytest.FixtureRequest) -> Path:
    """The test's layout file (``@pytest.mark.minifab_layout``), resolved; an error names what was looked for."""
    from minifab.testing.layouts import resolve_layout

    layout, _ = _marker_args(request)
    return resolve_layout(layout, request.path.parent, f"@pytest.mark.minifab_layout(...) on {request.node.nodeid}")


@pytest.fixture
def minifab_factory(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Any]:
    """A real factory on the test's layout (`minifab.testing.factory.Factory`): ``await minifab_factory.start(...)``,
    waits, faults; stopped and audited when the test body returns."""
    from minifab.testing.factory import Factory

    layout, expected = _marker_args(request)
    config = request.config
    yield from _handle(request, Factory(workdir=tmp_path / "minifab", layout=layout, expect=expected,
                                        plant=config.getoption("minifab_plant"),
                                        keep=config.getoption("minifab_keep"), base=request.path.parent,
                                        origin=request.node.nodeid))


@pytest.fixture
def minifab_virtual_factory(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Any]:
    """A virtual-time factory on the test's layout (`minifab.testing.virtual.VirtualFactory`); audited when the
    test body returns."""
    from minifab.testing.virtual import VirtualFactory

    layout, expected = _marker_args(request)
    yield from _handle(request, VirtualFactory(workdir=tmp_path / "minifab-virtual", layout=layout,
                                               expect=expected, keep=request.config.getoption("minifab_keep"),
                                               base=request.path.parent, origin=request.node.nodeid))
