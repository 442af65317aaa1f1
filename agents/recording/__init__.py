"""Run recordings (docs/recording-format.md): record values (`records`), reading and merging (`reader`), writing
(`writer`). Every public name of the three modules is importable from here, e.g. ``from minifab.agents import
recording as rec; rec.State(...)``."""

from minifab.agents.recording.reader import *  # noqa: F403
from minifab.agents.recording.records import *  # noqa: F403
from minifab.agents.recording.writer import *  # noqa: F403
