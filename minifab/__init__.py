"""minifab: robot couriers on a shared planar platen, no central computer.

The design's rooms install as subpackages (see docs/contributing.md): `minifab.control` (the hybrid controller's
numerics), `minifab.protocol` (the reservation protocol), `minifab.layouts` (factory layouts) and `minifab.agents`
(composition: planning, brain, runtime, fleet simulation, monitor, recording, pictures and the `minifab` CLI).
"""

from __future__ import annotations

from importlib import metadata
from pkgutil import extend_path

# In a source checkout this folder may shadow the installed package: let the subpackages be found either way.
__path__ = extend_path(__path__, __name__)

try:
    __version__ = metadata.version("minifab")
except metadata.PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
