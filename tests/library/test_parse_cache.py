"""The parse cache of load_module: a second load of the same bytes comes from the cache and
equals the parsed module; changed bytes parse again; a broken entry is parsed again."""

from __future__ import annotations

import pickle

from modarm_jax.library import load_library


def _state(lib):
    return [pickle.dumps(m) for m in lib.modules]


def test_second_load_comes_from_the_cache_and_equals_the_parse(tiny_library, tmp_path, monkeypatch):
    import shutil

    monkeypatch.setenv("MODARM_CACHE_DIR", str(tmp_path / "cache"))
    folder = tmp_path / "lib"
    shutil.copytree(tiny_library.path, folder)
    first = load_library(folder)
    entries = sorted((tmp_path / "cache" / "modules").glob("*.pickle"))
    assert len(entries) == len(first.modules)
    again = load_library(folder)
    assert _state(again) == _state(first)
    # an edited module parses again (and only that one gets a new entry)
    urdf = folder / "link_300.urdf"
    urdf.write_text(urdf.read_text().replace('<mass value="', '<mass value="1'))
    edited = load_library(folder)
    i = edited.names.index("link_300")
    assert edited.modules[i].mass > first.modules[i].mass
    assert len(list((tmp_path / "cache" / "modules").glob("*.pickle"))) == len(entries) + 1
    # broken entries are parsed again
    for e in (tmp_path / "cache" / "modules").glob("*.pickle"):
        e.write_bytes(b"not a pickle")
    assert _state(load_library(folder)) == _state(edited)


def test_no_cache_when_the_compilation_cache_is_off(tiny_library, tmp_path, monkeypatch):
    monkeypatch.setenv("MODARM_CACHE_DIR", "off")
    assert len(load_library(tiny_library.path).modules) == len(tiny_library.modules)
    assert not any(tmp_path.iterdir())
