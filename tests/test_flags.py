"""The flag table: every console script and sub-command, its parser as the program builds it.

Each command line below is run in this process up to its ``parse_args`` (which is intercepted), so
what is checked is the parser the program really uses, sub-commands dispatched by hand included:

- every parser uses sncm.cli's formatter (defaults shown by argparse);
- no help line types a default by hand where argparse shows it (a stale copy waiting to happen);
- one flag per concept (sncm.cli.FLAGS): the refused synonyms appear nowhere, and ``--int8`` takes
  the same values everywhere;
- every command line's ``--help`` exits 0 (in a subprocess, as a user runs it).
"""

from __future__ import annotations

import argparse
import importlib
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from sncm.cli import FLAGS, _Defaults, shows_default

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
BIN = Path(sys.executable).parent

# Every command line a user types, sub-commands dispatched by hand included (argparse sub-parsers
# are walked from their parent).
COMMAND_LINES = [
    ("sncm-train",),
    ("sncm-export",),
    ("sncm-export", "inspect"),
    ("sncm-serve",),
    ("sncm-sim",),
    ("sncm-bench",),
    ("sncm-bench", "corl"),
    ("sncm-bench", "compare"),
    ("sncm-bench", "report"),
    ("sncm-bench", "junctions"),
    ("sncm-bench", "nocrash"),
    ("sncm-bench", "monitor", "run"),
    ("sncm-bench", "monitor", "report"),
    ("sncm-bench", "monitor", "pack"),
    ("sncm-carla",),
    ("sncm",),
    ("sncm", "experiment", "run"),
    ("sncm", "results"),
    ("sncm", "study", "report"),
    ("sncm", "study", "job"),
    ("sncm", "study", "assemble"),
    ("sncm", "study", "pack"),
    ("sncm-visualize",),
]
# The words that only dispatch (their --help lists what follows them).
DISPATCH_ONLY = [("sncm-bench", "monitor"), ("sncm", "experiment")]


class _Captured(Exception):
    def __init__(self, parser):
        self.parser = parser


def _parser_of(line: tuple[str, ...], monkeypatch) -> argparse.ArgumentParser:
    def capture(self, *args, **kwargs):
        raise _Captured(self)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", capture)
    monkeypatch.setattr(argparse.ArgumentParser, "parse_known_args", capture)
    module, func = SCRIPTS[line[0]].split(":")
    main = getattr(importlib.import_module(module), func)
    try:
        main(list(line[1:]))
    except _Captured as got:
        return got.parser
    finally:
        monkeypatch.undo()
    raise AssertionError(f"{' '.join(line)} returned without parsing its arguments")


def _walk(name: str, parser: argparse.ArgumentParser):
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub, sub_parser in action.choices.items():
                yield from _walk(f"{name} {sub}", sub_parser)


@pytest.fixture(scope="module")
def parsers():
    mp = pytest.MonkeyPatch()
    found: dict[str, argparse.ArgumentParser] = {}
    for line in COMMAND_LINES:
        top = " ".join(line)
        for name, parser in _walk(top, _parser_of(line, mp)):
            if name == top:
                found[name] = parser  # the real parser beats a parent's dispatch-only stub
            else:
                found.setdefault(name, parser)
    return found


def _options(parser):
    return [a for a in parser._actions if a.option_strings and a.help != argparse.SUPPRESS]


def test_every_console_script_and_hand_dispatched_sub_command_is_in_the_table(parsers):
    assert {line[0] for line in COMMAND_LINES} == set(SCRIPTS)
    from sncm.evaluation.bench import SUBCOMMANDS

    for sub in SUBCOMMANDS:
        if sub != "run":  # the bare form's alias of corl
            assert f"sncm-bench {sub}" in parsers or ("sncm-bench", sub) in DISPATCH_ONLY, sub
    assert "sncm demo" in parsers and "sncm results fetch" in parsers and "sncm-sim collect" in parsers


def test_every_parser_shows_its_defaults_through_argparse(parsers):
    bad = [name for name, p in parsers.items() if not issubclass(p.formatter_class, _Defaults)]
    assert not bad, f"parsers without sncm.cli's formatter: {bad}"


def test_no_help_types_a_default_that_argparse_shows(parsers):
    typed = re.compile(r"\bdefault\b", re.I)
    bad = [
        f"{name} {a.option_strings[-1]}: {a.help!r}"
        for name, p in parsers.items()
        for a in _options(p)
        if shows_default(a)
        and a.help
        and "%(default)" not in a.help
        and typed.search(a.help)
        and "default" not in (a.choices or ())  # a choice named default
    ]
    assert not bad, "defaults typed by hand (argparse already shows them):\n" + "\n".join(bad)


def test_one_flag_per_concept(parsers):
    bad = []
    for concept, (flag, synonyms) in FLAGS.items():
        for name, p in parsers.items():
            for a in _options(p):
                for s in a.option_strings:
                    if s in synonyms:
                        bad.append(f"{name}: {s} ({concept}: {flag})")
    assert not bad, "\n".join(bad)


def test_int8_takes_the_same_values_everywhere(parsers):
    seen = []
    for name, p in parsers.items():
        for a in _options(p):
            if "--int8" in a.option_strings:
                seen.append(name)
                assert a.choices and {"true", "false"} <= set(a.choices), (name, a.choices)
                assert a.nargs == "?" and a.const == "true", f"{name}: a bare --int8 must mean true"
    assert {"sncm-export", "sncm-serve"} <= set(seen)


def test_out_is_where_a_command_writes(parsers):
    """``--out``'s help never calls it something read (a folder another command wrote is --run)."""
    bad = [
        f"{name}: {a.help!r}"
        for name, p in parsers.items()
        for a in _options(p)
        if "--out" in a.option_strings and a.help and re.search(r"\bwrote\b|\bread\b", a.help)
    ]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("line", COMMAND_LINES + DISPATCH_ONLY, ids=" ".join)
def test_help_exits_0(line):
    proc = subprocess.run(
        [str(BIN / line[0]), *line[1:], "--help"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "usage:" in proc.stdout


def test_every_option_says_what_it_does(parsers):
    bad = [
        f"{name} {a.option_strings[-1]}"
        for name, p in parsers.items()
        for a in _options(p)
        if not (a.help or "").strip() and not isinstance(a, argparse._HelpAction)
    ]
    assert not bad, "options without help: " + ", ".join(bad)
