"""Every console script, and every command line the READMEs show, answers ``--help``.

The READMEs' command lines are found in their code (indented or fenced blocks): a line whose first
word (after ``VAR=value`` assignments and a ``.venv/bin/`` prefix) is one of pyproject's console
scripts, or ``python -m sncm....``. What is run is the program, its sub-commands (the plain words
after it, before the first option or path) and ``--help``: so a renamed module, a sub-command that
went away or an entry point that no longer imports fails here.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = sorted(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"])
BIN = Path(sys.executable).parent
READMES = sorted(p for p in ROOT.rglob("README.md") if ".venv" not in p.parts and "runs" not in p.parts)
_WORD = re.compile(r"^[a-z][a-z_]*$")


def _code_lines(text: str) -> list[str]:
    out, fenced = [], False
    for line in text.splitlines():
        if line.strip().startswith("```"):
            fenced = not fenced
            continue
        if fenced or line.startswith("    "):
            out.append(line.strip())
    return out


def _command(line: str) -> tuple[str, ...] | None:
    """(program, sub-commands...) of a README line, or None when it runs none of ours."""
    tokens = line.replace("\\", " ").split()
    while tokens and re.match(r"^[A-Z_][A-Z0-9_]*=", tokens[0]):
        tokens = tokens[1:]
    if not tokens:
        return None
    first = tokens[0].removeprefix(".venv/bin/")
    if first in ("python", "python3", "torchrun") and "-m" in tokens[:-1]:  # python -m / torchrun ... -m
        module = tokens[tokens.index("-m") + 1]
        return ("-m", module) if module.startswith("sncm.") else None
    if first not in SCRIPTS:
        return None
    subs = []
    for t in tokens[1:3]:
        if not _WORD.match(t):
            break
        subs.append(t)
    return (first, *subs)


def readme_commands() -> list[tuple[str, ...]]:
    found = set()
    for readme in READMES:
        for line in _code_lines(readme.read_text()):
            cmd = _command(line)
            if cmd is not None:
                found.add(cmd)
    return sorted(found)


def _help(cmd: tuple[str, ...]) -> tuple[tuple[str, ...], int, str]:
    argv = [sys.executable, "-m", cmd[1]] if cmd[0] == "-m" else [str(BIN / cmd[0]), *cmd[1:]]
    env = {k: v for k, v in os.environ.items() if not k.startswith("SNCM_")}
    proc = subprocess.run([*argv, "--help"], capture_output=True, text=True, timeout=120, env=env)
    return cmd, proc.returncode, proc.stdout + proc.stderr


def test_the_readme_parser_finds_the_commands_people_run():
    cmds = readme_commands()
    for expected in [
        ("sncm", "demo"),
        ("sncm-serve",),
        ("sncm-bench", "junctions"),
        ("sncm-export", "inspect"),
    ]:
        assert expected in cmds, cmds
    assert _command("SNCM_PORT=9000 .venv/bin/sncm-serve --bundle runs/demo/bundle") == ("sncm-serve",)
    assert _command("sncm study report runs/study --out x") == ("sncm", "study", "report")
    assert _command("ls -la") is None and _command("python -m pip install x") is None
    assert _command("torchrun --nproc_per_node 4 -m sncm.training.cli --data d") == (
        "-m",
        "sncm.training.cli",
    )


def test_every_console_script_and_readme_command_answers_help():
    cmds = sorted(set(readme_commands()) | {(s,) for s in SCRIPTS})
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(_help, cmds))
    bad = [f"{' '.join(c)} --help: exit {rc}\n{out[-600:]}" for c, rc, out in results if rc != 0]
    assert not bad, "\n\n".join(bad)
    for c, _, out in results:
        assert "usage:" in out.lower(), (c, out[:300])


@pytest.mark.parametrize("old", ["sncm.clients.bench", "sncm.clients.demo", "sncm.clients.study"])
def test_old_module_paths_are_gone(old):
    """README's Changes: the evaluation and the workflows left sncm.clients."""
    import importlib

    with pytest.raises(ModuleNotFoundError):
        importlib.import_module(old)
