"""Every input file (task, design, library.json, module URDF, sweep grid) goes through one
reader: a file that is not UTF-8, a directory, a FIFO or a missing path is a ModarmError naming
the path, never a traceback or a read that blocks."""

from __future__ import annotations

import json
import os

import pytest
from urdfs import write_library

from modarm_jax import ModarmError
from modarm_jax.library import load_design, load_library, load_module
from modarm_jax.sweep import load_sweep
from modarm_jax.tasks import load_tasks

READERS = {
    "task file": lambda p, lib: load_tasks(p),
    "design file": lambda p, lib: load_design(p, lib),
    "module URDF": lambda p, lib: load_module(p),
    "sweep grid": lambda p, lib: load_sweep(p),
}
GOOD = {
    "task file": json.dumps({"tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1]}]}),
    "design file": json.dumps({"modules": ["base", "roll", "link_300", "gripper"]}),
}


def _bad(tmp_path, case: str):
    p = tmp_path / "input"
    if case == "not UTF-8":
        p.write_bytes(b'{"tasks": "\xff\xfe caf\xe9"}')
        return p, r"not UTF-8 text \(byte 0xff at offset 11\)|broken XML"
    if case == "directory":
        p.mkdir()
        return p, "is a directory"
    if case == "FIFO":
        os.mkfifo(p)
        return p, "not a regular file"
    return tmp_path / "missing.json", "cannot read"


@pytest.mark.parametrize("case", ["not UTF-8", "directory", "FIFO", "missing"])
@pytest.mark.parametrize("reader", sorted(READERS))
@pytest.mark.bad_input
def test_bad_input_files_name_the_path(tmp_path, tiny_library, reader, case):
    path, message = _bad(tmp_path, case)
    with pytest.raises(ModarmError, match=message) as info:
        READERS[reader](path, tiny_library)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("case", ["not UTF-8", "directory", "FIFO"])
@pytest.mark.bad_input
def test_a_bad_library_json_names_it(tmp_path, case):
    folder = write_library(tmp_path / "lib")
    (folder / "library.json").unlink(missing_ok=True)
    target, message = _bad(tmp_path, case)
    os.replace(target, folder / "library.json")
    with pytest.raises(ModarmError, match=message) as info:
        load_library(folder)
    assert "library.json" in str(info.value)


def test_a_byte_order_mark_is_accepted(tmp_path, tiny_library):
    for reader, text in GOOD.items():
        p = tmp_path / f"{reader.replace(' ', '_')}.json"
        p.write_bytes(b"\xef\xbb\xbf" + text.encode())
        READERS[reader](p, tiny_library)
