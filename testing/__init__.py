"""minifab.testing: a pytest plugin and helpers for users' own multi-agent integration tests of their factory
(docs/testing.md): real and virtual-time factories, fault injection, audit on teardown, assertion helpers.

The names below are imported on first use (``from minifab.testing import assert_clean``), so that importing the
package — which pytest does for every run once minifab is installed — stays cheap.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__all__ = ["CHECKS", "Factory", "FactoryAuditError", "VirtualFactory", "assert_clean", "assert_missions",
           "assert_throughput", "assert_waits_below", "moment_picture"]

_HOMES = {"CHECKS": "assertions", "FactoryAuditError": "assertions", "assert_clean": "assertions",
          "assert_missions": "assertions", "assert_throughput": "assertions", "assert_waits_below": "assertions",
          "Factory": "factory", "VirtualFactory": "virtual", "moment_picture": "picture"}


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'minifab.testing' has no attribute {name!r}")
    return getattr(import_module(f"minifab.testing.{home}"), name)
