"""The `modarm` parser and main: clean one-line errors, global options before or after the
command, and the persistent compilation cache."""

from __future__ import annotations

import json

import pytest

from modarm_jax.cli import build_parser, main

DEMO_DESIGN = "experiments/tasks/demo_design.json"
DEMO_TASKS = "experiments/tasks/demo_tasks.json"


@pytest.mark.bad_input
def test_errors_are_one_line_messages(tmp_path, capsys):
    bad = tmp_path / "design.json"
    bad.write_text(json.dumps({"modules": ["shoulder", "gripper"]}))
    assert main(["export", str(bad), "--mjcf", str(tmp_path / "x.xml")]) == 2
    err = capsys.readouterr().err
    assert "must start with a base" in err and str(bad) in err and "Traceback" not in err
    tasks = tmp_path / "tasks.json"
    tasks.write_text(json.dumps({"tasks": [{"position": [0, 0, 0.5], "direction": [0, 0, 0]}]}))
    from helpers import ROOT

    assert main(["check", str(ROOT / DEMO_DESIGN), str(tasks)]) == 2
    assert "tasks[0].direction: zero direction" in capsys.readouterr().err
    assert main(["--library", str(tmp_path / "missing"), "library"]) == 2
    assert "library folder does not exist" in capsys.readouterr().err


COMMANDS = [
    ["library"],
    ["library", "import", "modules.json", "--out", "o"],
    ["check", "d.json", "t.json"],
    ["export", "d.json", "--mjcf", "a.xml"],
    ["search", "TASKS.json", "--out", "o"],
    ["train", "--out", "o"],
    ["evaluate", "d.json"],
    ["sweep", "g.toml"],
]


@pytest.mark.parametrize("argv", COMMANDS, ids=lambda a: " ".join(a[:2]))
def test_global_options_are_accepted_after_every_command(argv):
    p = build_parser()
    before = vars(p.parse_args(["--library", "DIR", *argv]))
    after = vars(p.parse_args([*argv, "--library", "DIR"]))
    assert before == after and after["library"] == "DIR"
    assert p.parse_args(argv).library is None
    # given in both places, the one after the command wins
    assert p.parse_args(["--library", "A", *argv, "--library", "B"]).library == "B"


def test_library_after_the_command_gives_the_same_listing(tiny_library, capsys):
    assert main(["--library", str(tiny_library.path), "library"]) == 0
    before = capsys.readouterr().out
    assert main(["library", "--library", str(tiny_library.path)]) == 0
    after = capsys.readouterr().out
    assert before == after and str(tiny_library.path) in after
    assert main(["--library", "missing", "library", "--library", str(tiny_library.path)]) == 0
    assert capsys.readouterr().out == before


def test_search_with_the_library_after_the_command(tiny_library, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"tasks": [{"position": [0.1, 0.2], "direction": [0, 0, 1]}]}))
    assert main(["search", str(bad), "--out", str(tmp_path / "o"), "--library",
                 str(tmp_path / "missing")]) == 2  # fmt: skip
    assert "library folder does not exist" in capsys.readouterr().err
    assert main(["search", str(bad), "--out", str(tmp_path / "o"), "--library",
                 str(tiny_library.path)]) == 2  # fmt: skip
    assert "tasks[0].position" in capsys.readouterr().err


@pytest.mark.bad_input
@pytest.mark.parametrize(
    "argv, message",
    [
        (
            ["search", "t.json", "--out", "o", "--method", "bogus"],
            "argument --method: invalid choice",
        ),
        (["check", "d.json", "t.json", "--restarts", "abc"], "argument --restarts: invalid int"),
        (["evaluate"], "the following arguments are required: design"),
        (["bogus"], "argument command: invalid choice: 'bogus'"),
    ],
)
def test_a_malformed_command_line_is_one_line_and_exit_2(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert message in err and "--help" in err and "Traceback" not in err


def test_help_says_where_global_options_go(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "modarm search TASKS.json --library DIR" in text and "wins" in text


def test_search_renders_pictures_only_on_request():
    p = build_parser()
    base = ["search", "t.json", "--out", "o"]
    assert p.parse_args(base).pictures is False
    assert p.parse_args([*base, "--pictures"]).pictures is True
    assert p.parse_args([*base, "--no-render"]).pictures is False  # the former opt-out
