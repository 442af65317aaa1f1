"""Certify once: a content-addressed on-disk cache of layout validation and plant certification (issue 14).

Loading the minifactory with every goal certified (`minifab.layouts.loader.load_layout`) and certifying it for the
planar plant (`minifab.layouts.plant.certify_layout_for_plant`) costs seconds of CPU in every process that needs it.
The results are pure functions of their inputs, so they are computed once and kept on disk.

Key. SHA-256 of: the layout file's *parsed* content (its TOML as canonical JSON: comments and layout of the text do
not matter), the courier and controller parameters it loads to (the defaults of Table 1 included), the plant and
control period (plant entries), what is cached (``layout`` with or without goal certificates, ``plant``), and a hash
of the certifying code itself: the source of every module of `minifab.control` and `minifab.layouts`, and the
versions of Python, numpy and shapely. A change to any of them is a miss; a version string alone would serve stale
certificates after the control code changes.

Entry. One file ``<key>.entry``: a magic line, then HMAC-SHA256 (keyed with the cache directory's own random
``key``, created once with mode 0600) over the key and the payload, then the payload (a pickle). An entry is
unpickled only after its MAC verifies, so the cache never runs bytes it did not write itself; a corrupt, truncated,
foreign or unreadable entry is recomputed and rewritten, never trusted. A key file that is not the user's own or is
readable or writable by others disables the cache (with a warning) rather than be trusted.

Concurrent writers. Each writer writes a temporary file in the cache directory and `os.replace`s it onto the
entry (atomic on POSIX): readers see either no entry or a whole one, and two processes filling the same entry at
once write equal results. The key file is created the same way (`os.link` of a complete temporary file, which
fails if another process got there first; the loser then reads the winner's key).

Location. ``--cache-dir`` (`CacheSettings`), else ``$MINIFAB_CACHE_DIR``, else ``$XDG_CACHE_HOME/minifab``, else
``~/.cache/minifab``; ``--no-cache`` disables it. Entries are never pruned (a few hundred kB each).
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import hashlib
import hmac
import json
import logging
import os
import pickle
import sys
import tempfile
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

from minifab.control.plant import PlantConfig
from minifab.layouts.loader import load_layout, parse_layout
from minifab.layouts.model import Layout
from minifab.layouts.plant import PlantLayout, certify_layout_for_plant
from minifab.layouts.validation import parse_toml_text, read_text_file

__all__ = ["CACHE_ENV", "FORMAT", "CacheSettings", "CacheState", "Cached", "LayoutCache", "code_hash",
           "default_cache_dir", "load_layout_cached", "plant_layout_cached"]

_log = logging.getLogger("minifab.layouts.cache")

#: The environment variable that moves the cache.
CACHE_ENV = "MINIFAB_CACHE_DIR"
#: Version of the entry format (part of every key).
FORMAT = 1
_MAGIC = b"minifab-cache 1\n"
_MAC_SIZE = hashlib.sha256().digest_size
_KEY_FILE = "key"


class CacheState(enum.StrEnum):
    """What the cache did for one result."""

    WARM = "warm"  # a verified entry was used
    COLD = "cold"  # no entry: computed and stored
    RECOMPUTED = "recomputed"  # the entry was corrupt or unreadable: computed and stored again
    OFF = "off"  # no cache: computed


@dataclass(frozen=True)
class Cached:
    """A result and what the cache did for it.

    Parameters
    ----------
    value : Any
        The `Layout` or `PlantLayout`.
    state : CacheState
        Warm, cold, recomputed or off.
    """

    value: Any
    state: CacheState


def default_cache_dir() -> Path:
    """The cache directory without ``--cache-dir``.

    Returns
    -------
    Path
        ``$MINIFAB_CACHE_DIR``, else ``$XDG_CACHE_HOME/minifab``, else ``~/.cache/minifab``.
    """
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "minifab"


@dataclass(frozen=True)
class CacheSettings:
    """Where the cache lives, or that there is none (``--cache-dir``, ``--no-cache``).

    Parameters
    ----------
    directory : Path or None, optional
        The cache directory; None: `default_cache_dir`.
    enabled : bool, optional
        False: compute everything, read and write nothing.
    """

    directory: Path | None = None
    enabled: bool = True

    def open(self) -> LayoutCache | None:
        """The cache these settings name.

        Returns
        -------
        LayoutCache or None
            None when disabled.
        """
        if not self.enabled:
            return None
        return LayoutCache(self.directory if self.directory is not None else default_cache_dir())


@cache
def code_hash() -> str:
    """A hash of the code that validates and certifies layouts (computed once per process).

    Returns
    -------
    str
        SHA-256 (hex) over the source of every module of `minifab.control` and `minifab.layouts` (by name) and the
        versions of Python, numpy and shapely.
    """
    import numpy
    import shapely

    import minifab.control
    import minifab.layouts

    digest = hashlib.sha256()
    digest.update(f"python {sys.version_info[:3]} numpy {numpy.__version__} shapely {shapely.__version__}\n".encode())
    for package in (minifab.control, minifab.layouts):
        for folder in package.__path__:
            for source in sorted(Path(folder).rglob("*.py")):
                digest.update(f"{package.__name__}/{source.relative_to(folder).as_posix()}\n".encode())
                digest.update(hashlib.sha256(source.read_bytes()).digest())
    return digest.hexdigest()


def _canonical(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_canonical(v) for v in value]
    if isinstance(value, float):
        return repr(value)  # exact, and nan/inf stay JSON
    if isinstance(value, str | int | bool) or value is None:
        return value
    return f"{type(value).__name__}:{value.isoformat() if hasattr(value, 'isoformat') else value!r}"


class LayoutCache:
    """The on-disk cache in one directory (see the module docstring).

    Parameters
    ----------
    directory : Path
        The cache directory (created when first written).
    """

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self._mac_key: bytes | None = None
        self._broken = False

    # --- keys and MACs ------------------------------------------------------------------------------------
    def key(self, kind: str, content: Any, layout: Layout, extra: Any = None) -> str:
        """The entry key of one result.

        Parameters
        ----------
        kind : str
            What is cached (``layout``, ``layout-uncertified``, ``plant``).
        content : Any
            The layout's parsed TOML.
        layout : Layout
            The layout loaded without goal certificates (its courier and controller parameters are keyed).
        extra : Any, optional
            Further inputs (the plant and the control period), keyed by their ``repr``.

        Returns
        -------
        str
            SHA-256 (hex).
        """
        text = json.dumps({"format": FORMAT, "kind": kind, "code": code_hash(), "content": _canonical(content),
                           "courier": repr(layout.courier), "params": repr(layout.params), "extra": repr(extra)},
                          sort_keys=True, ensure_ascii=True)
        return hashlib.sha256(text.encode()).hexdigest()

    def _secret(self, create: bool) -> bytes | None:
        """The directory's MAC key (created if asked and missing); None if missing or not to be trusted."""
        if self._mac_key is not None or self._broken:
            return self._mac_key
        path = self.directory / _KEY_FILE
        if create and not path.exists():
            try:
                self.directory.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(dir=self.directory, prefix=".key-")
                try:
                    os.write(fd, os.urandom(32))
                    os.close(fd)
                    with contextlib.suppress(FileExistsError):  # another process created it first: use theirs
                        os.link(tmp, path)
                finally:
                    os.unlink(tmp)
            except OSError as error:
                _log.warning("layout cache %s: cannot create its key (%s); not caching", self.directory, error)
                self._broken = True
                return None
        try:
            with open(path, "rb") as handle:
                info = os.fstat(handle.fileno())
                secret = handle.read()
        except FileNotFoundError:
            return None
        except OSError as error:
            _log.warning("layout cache %s: cannot read %s (%s); not caching", self.directory, path, error)
            self._broken = True
            return None
        if len(secret) != 32 or info.st_uid != os.getuid() or info.st_mode & 0o077:
            _log.warning("layout cache %s: %s is not a 32-byte key of this user with mode 0600; not caching (remove "
                        "it to start the cache afresh)", self.directory, path)
            self._broken = True
            return None
        self._mac_key = secret
        return secret

    @staticmethod
    def _mac(secret: bytes, key: str, payload: bytes) -> bytes:
        return hmac.new(secret, key.encode() + b"\n" + payload, hashlib.sha256).digest()

    def entry_path(self, key: str) -> Path:
        """The file of one entry.

        Parameters
        ----------
        key : str
            The entry's key (`key`).

        Returns
        -------
        Path
            ``<directory>/<key>.entry``.
        """
        return self.directory / f"{key}.entry"

    # --- entries ------------------------------------------------------------------------------------------
    def get(self, key: str) -> tuple[Any, bool]:
        """The verified value of one entry.

        Parameters
        ----------
        key : str
            The entry's key.

        Returns
        -------
        tuple of (Any, bool)
            (the value, True) for a verified entry; (None, False) for none; (None, True) for an entry that exists
            but is corrupt, foreign or unreadable (it will be recomputed).
        """
        path = self.entry_path(key)
        try:
            blob = path.read_bytes()
        except FileNotFoundError:
            return None, False
        except OSError as error:
            _log.warning("layout cache: cannot read %s (%s); recomputing", path, error)
            return None, True
        secret = self._secret(create=False)
        head = len(_MAGIC) + _MAC_SIZE
        if secret is None or len(blob) < head or not blob.startswith(_MAGIC):
            return None, True
        mac, payload = blob[len(_MAGIC):head], blob[head:]
        if not hmac.compare_digest(mac, self._mac(secret, key, payload)):
            _log.warning("layout cache: %s fails its check; recomputing", path)
            return None, True
        try:
            return pickle.loads(payload), True  # authenticated above with this directory's own key
        except Exception as error:  # a verified entry of an incompatible library version
            _log.warning("layout cache: %s cannot be read (%s); recomputing", path, error)
            return None, True

    def put(self, key: str, value: Any) -> bool:
        """Store one entry atomically (temporary file, then `os.replace`).

        Parameters
        ----------
        key : str
            The entry's key.
        value : Any
            The value (picklable).

        Returns
        -------
        bool
            Whether it was written (a failure to write is logged, not raised: the cache is an optimisation).
        """
        secret = self._secret(create=True)
        if secret is None:
            return False
        try:
            payload = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as error:  # a value that cannot be stored is still a valid result
            _log.warning("layout cache: cannot store a %s (%s)", type(value).__name__, error)
            return False
        tmp = None

        try:
            fd, tmp = tempfile.mkstemp(dir=self.directory, prefix=".entry-")
            with os.fdopen(fd, "wb") as handle:
                handle.write(_MAGIC + self._mac(secret, key, payload) + payload)
            os.replace(tmp, self.entry_path(key))
            tmp = None
            return True
        except OSError as error:
            _log.warning("layout cache %s: cannot write an entry (%s)", self.directory, error)
            return False
        finally:
            if tmp is not None:
                _unlink_quietly(tmp)

    def lookup(self, key: str, compute: Any) -> Cached:
        """The entry's value, or ``compute()`` stored under `key`.

        Parameters
        ----------
        key : str
            The entry's key.
        compute : callable
            Computes the value on a miss (its exceptions propagate; nothing is stored then).

        Returns
        -------
        Cached
            The value and the cache state.
        """
        value, existed = self.get(key)
        if value is not None:
            return Cached(value, CacheState.WARM)
        value = compute()
        self.put(key, value)
        return Cached(value, CacheState.RECOMPUTED if existed else CacheState.COLD)


def _unlink_quietly(path: str) -> None:
    with contextlib.suppress(OSError):
        os.unlink(path)


def _read(path: Path) -> tuple[str, Any]:
    """The layout file's text and parsed TOML; any unreadable, non-UTF-8 or malformed file is the loader's usual
    `LayoutError` naming the file and the rule (`minifab.layouts.validation`)."""
    text = read_text_file(path, "layout")
    return text, parse_toml_text(text, str(path), "layout")


def _with_path(layout: Layout, path: str) -> Layout:
    return layout if layout.path == path else dataclasses.replace(layout, path=path)


def _rekeyed(plant_layout: PlantLayout, path: str) -> PlantLayout:
    """An unpickled `PlantLayout` with its id-keyed certificates re-keyed (ids change across processes) and the
    path of this load (an entry is shared by equal files)."""
    certificates = {id(pc.certificate): pc for pc in plant_layout.certificates.values()}
    return dataclasses.replace(plant_layout, base=_with_path(plant_layout.base, path),
                               layout=_with_path(plant_layout.layout, path), certificates=certificates)


def load_layout_cached(path: str | Path, *, certify_goals: bool = True,
                       cache: LayoutCache | None = None) -> Cached:
    """`minifab.layouts.loader.load_layout` through the cache.

    Parameters
    ----------
    path : str or Path
        The layout file.
    certify_goals : bool, optional
        As `load_layout`'s.
    cache : LayoutCache or None, optional
        The cache; None: load without one.

    Returns
    -------
    Cached
        The `Layout` and the cache state.

    Raises
    ------
    LayoutError
        As `load_layout` (a bad layout is never cached).
    """
    path = Path(path)
    if cache is None:
        return Cached(load_layout(path, certify_goals=certify_goals), CacheState.OFF)
    text, content = _read(path)
    bare = parse_layout(text, str(path), certify_goals=False)  # validation; the keyed parameters
    if not certify_goals:
        return Cached(bare, CacheState.OFF)  # cheap: nothing worth caching
    key = cache.key("layout", content, bare)
    result = cache.lookup(key, lambda: parse_layout(text, str(path), certify_goals=True))
    return Cached(_with_path(result.value, str(path)), result.state)


def plant_layout_cached(path: str | Path, plant: PlantConfig | None = None, control_period: float = 1e-3, *,
                        cache: LayoutCache | None = None) -> Cached:
    """`certify_layout_for_plant` of the layout file (loaded without goal certificates) through the cache.

    Parameters
    ----------
    path : str or Path
        The layout file.
    plant : PlantConfig or None, optional
        The plant; None: the default `PlantConfig()`.
    control_period : float, optional
        The control period (s).
    cache : LayoutCache or None, optional
        The cache; None: certify without one.

    Returns
    -------
    Cached
        The `PlantLayout` and the cache state.

    Raises
    ------
    LayoutError
        A bad layout, or a `PlantCertificationError` (neither is cached).
    """
    path = Path(path)
    plant = plant if plant is not None else PlantConfig()
    text, content = _read(path)
    bare = parse_layout(text, str(path), certify_goals=False)
    if cache is None:
        return Cached(certify_layout_for_plant(bare, plant, control_period), CacheState.OFF)
    key = cache.key("plant", content, bare, (plant, float(control_period)))
    result = cache.lookup(key, lambda: certify_layout_for_plant(bare, plant, control_period))
    return Cached(_rekeyed(result.value, str(path)), result.state)
