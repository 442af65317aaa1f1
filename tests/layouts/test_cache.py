"""The certification cache (`minifab.layouts.cache`): a warm entry gives the same result, a changed layout, parameter,
plant or code misses, a corrupt or foreign entry is recomputed (never trusted), and two processes filling it at once
agree."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from minifab.control.plant import PlantConfig
from minifab.control.sensing import SensorModel
from minifab.layouts import cache as cache_module
from minifab.layouts.cache import CacheSettings, CacheState, LayoutCache, load_layout_cached, plant_layout_cached
from minifab.layouts.errors import LayoutError
from minifab.layouts.loader import bundled_layout
from minifab.layouts.plant import PlantLayout


@pytest.fixture
def layout_file(tmp_path):
    path = tmp_path / "corridor.toml"
    path.write_text(bundled_layout("l-corridor").read_text(encoding="utf-8"), encoding="utf-8")
    return path


def entries(cache: LayoutCache) -> list:
    return sorted(cache.directory.glob("*.entry"))


def same_plant_layout(a: PlantLayout, b: PlantLayout) -> None:
    assert a.summary() == b.summary()
    assert [s.certificate.as_dict() for s in a.layout.stations] == [s.certificate.as_dict() for s in b.layout.stations]
    for station in b.layout.stations:  # the id-keyed plant certificates are re-keyed after loading
        assert b.plant_certificate(station.certificate).certificate is station.certificate
    assert b.layout.areas == a.layout.areas


def test_warm_entries_give_the_same_layouts(tmp_path, layout_file):
    cache = LayoutCache(tmp_path / "cache")
    cold = plant_layout_cached(layout_file, cache=cache)
    warm = plant_layout_cached(layout_file, cache=LayoutCache(cache.directory))  # another process's view
    assert (cold.state, warm.state) == (CacheState.COLD, CacheState.WARM)
    same_plant_layout(cold.value, warm.value)
    assert len(warm.value.domain_checkers()) == len(cold.value.certificates)
    loaded = [load_layout_cached(layout_file, cache=LayoutCache(cache.directory)) for _ in range(2)]
    assert [r.state for r in loaded] == [CacheState.COLD, CacheState.WARM]
    assert [t.certificate.as_dict() for t in loaded[0].value.transitions] == \
        [t.certificate.as_dict() for t in loaded[1].value.transitions]
    key = cache.directory / "key"
    assert key.stat().st_mode & 0o777 == 0o600 and len(entries(cache)) == 2


def test_the_key_is_the_parsed_content_not_the_file(tmp_path, layout_file):
    cache = LayoutCache(tmp_path / "cache")
    plant_layout_cached(layout_file, cache=cache)
    other = tmp_path / "elsewhere.toml"  # same content, another name and comments: the same entry
    other.write_text("# a copy\n" + layout_file.read_text(encoding="utf-8"), encoding="utf-8")
    warm = plant_layout_cached(other, cache=cache)
    assert warm.state == CacheState.WARM
    assert warm.value.layout.path == warm.value.base.path == str(other)  # errors name the file loaded


@pytest.mark.parametrize("change", ["station", "controller", "period", "plant", "code"])
def test_a_changed_layout_parameter_plant_or_code_misses(tmp_path, layout_file, monkeypatch, change):
    cache = LayoutCache(tmp_path / "cache")
    base = plant_layout_cached(layout_file, cache=cache)
    text = layout_file.read_text(encoding="utf-8")
    kwargs: dict = {}
    if change == "station":
        layout_file.write_text(text.replace("dwell = 1.0", "dwell = 1.25", 1) if "dwell = 1.0" in text
                               else text + '\n[[station]]\nid = "extra"\npose = [0.3, 0.15, 0.0]\narea = "A1"\n',
                               encoding="utf-8")
    elif change == "controller":
        layout_file.write_text(text + "\n[controller]\nk = 790.0\n", encoding="utf-8")
    elif change == "period":
        kwargs["control_period"] = 2e-3
    elif change == "plant":
        kwargs["plant"] = PlantConfig(sensor=SensorModel(noise=2e-7))
    else:
        monkeypatch.setattr(cache_module, "code_hash", lambda: "another version of the certifying code")
    changed = plant_layout_cached(layout_file, cache=cache, **kwargs)
    assert changed.state == CacheState.COLD
    assert len(entries(cache)) == 2
    assert plant_layout_cached(layout_file, cache=cache, **kwargs).state == CacheState.WARM
    if change in ("period", "plant"):
        assert (changed.value.control_period, changed.value.plant) != (base.value.control_period, base.value.plant)


@pytest.mark.parametrize("damage", ["flip", "truncate", "foreign", "garbage"])
def test_a_corrupt_or_foreign_entry_is_recomputed_never_trusted(tmp_path, layout_file, damage):
    cache = LayoutCache(tmp_path / "cache")
    good = plant_layout_cached(layout_file, cache=cache).value
    (entry,) = entries(cache)
    blob = bytearray(entry.read_bytes())
    if damage == "flip":
        blob[len(blob) // 2] ^= 0x01
    elif damage == "truncate":
        del blob[len(blob) // 3:]
    elif damage == "foreign":  # a well-formed entry made with another directory's key: its MAC fails here
        (tmp_path / "other").mkdir()
        foreign = LayoutCache(tmp_path / "other")
        foreign.put(entry.stem, {"not": "a layout"})
        blob = bytearray(foreign.entry_path(entry.stem).read_bytes())
    else:
        blob = bytearray(b"\x80\x04not a pickle at all")
    entry.write_bytes(bytes(blob))
    again = plant_layout_cached(layout_file, cache=LayoutCache(cache.directory))
    assert again.state == CacheState.RECOMPUTED
    same_plant_layout(good, again.value)
    assert plant_layout_cached(layout_file, cache=LayoutCache(cache.directory)).state == CacheState.WARM  # rewritten


def test_a_key_others_may_read_disables_the_cache(tmp_path, layout_file):
    cache = LayoutCache(tmp_path / "cache")
    plant_layout_cached(layout_file, cache=cache)
    os.chmod(cache.directory / "key", 0o644)
    result = plant_layout_cached(layout_file, cache=LayoutCache(cache.directory))
    assert result.state == CacheState.RECOMPUTED  # not trusted, computed afresh


def test_bad_layouts_are_never_cached(tmp_path, layout_file):
    cache = LayoutCache(tmp_path / "cache")
    layout_file.write_text(layout_file.read_text(encoding="utf-8").replace('id = "A2"', 'id = "A1"', 1),
                           encoding="utf-8")
    with pytest.raises(LayoutError, match=r"corridor\.toml"):
        plant_layout_cached(layout_file, cache=cache)
    layout_file.write_text("name = [", encoding="utf-8")
    with pytest.raises(LayoutError, match="TOML syntax"):
        load_layout_cached(layout_file, cache=cache)
    assert entries(cache) == []


def test_settings_location_and_switch(tmp_path, monkeypatch):
    monkeypatch.setenv("MINIFAB_CACHE_DIR", str(tmp_path / "env"))
    assert CacheSettings().open().directory == tmp_path / "env"
    assert CacheSettings(directory=tmp_path / "flag").open().directory == tmp_path / "flag"
    assert CacheSettings(enabled=False).open() is None
    monkeypatch.delenv("MINIFAB_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert CacheSettings().open().directory == tmp_path / "xdg" / "minifab"


FILL = textwrap.dedent("""
    import json, sys
    from minifab.layouts.cache import LayoutCache, plant_layout_cached
    result = plant_layout_cached(sys.argv[1], cache=LayoutCache(sys.argv[2]))
    print(json.dumps({"state": str(result.state), "summary": result.value.summary()}))
""")


def test_two_processes_filling_the_cache_at_once_agree(tmp_path, layout_file):
    directory = tmp_path / "cache"
    cache_module.code_hash.cache_clear()  # the children and this process hash the working tree as it is now
    code = cache_module.code_hash()
    procs = [subprocess.Popen([sys.executable, "-c", FILL, str(layout_file), str(directory)], stdout=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = [json.loads(p.communicate(timeout=120)[0]) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    if cache_module.code_hash.__wrapped__() != code:  # control/ or layouts/ edited meanwhile: rightly two keys
        pytest.skip("the certifying code changed while the test ran")

    assert outs[0]["summary"] == outs[1]["summary"]
    assert {o["state"] for o in outs} <= {"cold", "warm"}
    cache = LayoutCache(directory)
    assert len(entries(cache)) == 1 and not list(directory.glob(".entry-*"))  # no temporary file left
    warm = plant_layout_cached(layout_file, cache=cache)
    assert warm.state == CacheState.WARM
    assert json.loads(json.dumps(warm.value.summary())) == outs[0]["summary"]
