"""The commands quoted inline in the documents' prose exist as written (issue 31: "inline commands in
prose included"): a `make` target is one of the Makefile's, and a `swarmtrack ...`, `python -m
swarmtrack_...` or `.venv/bin/python script.py` command's program and subcommand answer `--help`,
and every `--option` it names is in that help. Running them is the code blocks' business
(test_doc_examples.py); a renamed subcommand or a dropped option is caught here.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from functools import cache
from pathlib import Path

import pytest
from docblocks import REPO, inline_commands, inline_commands_of

BIN = Path(sys.executable).parent
OPTION = re.compile(r"(?<![\w-])--[a-z][\w-]*")
SUBCOMMANDS = re.compile(r"\{([\w,-]+)\}")  # argparse's "{run,report,...}" in a usage line


def make_targets() -> set[str]:
    text = (REPO / "Makefile").read_text()
    return set(re.findall(r"^([a-z][\w-]*):", text, re.MULTILINE))


@cache
def help_of(*argv: str) -> tuple[int, str]:
    out = subprocess.run([*argv, "--help"], cwd=REPO, capture_output=True, text=True, timeout=120)
    return out.returncode, out.stdout + out.stderr


def program(words: list[str]) -> tuple[list[str], list[str]]:
    """(the program's argv, the words after it) of a swarmtrack, python -m or script command."""
    if words[0].endswith("swarmtrack"):
        return [str(BIN / "swarmtrack")], words[1:]
    if words[0].endswith("python") and words[1] == "-m":
        return [sys.executable, "-m", words[2]], words[3:]
    return [sys.executable, words[1]], words[2:]


def problems_of(text: str) -> list[str]:
    """What is wrong with one inline command; [] when its target, subcommand and options exist."""
    if "<" in text:  # a pattern (python -m swarmtrack_<name>), not a command
        return []
    words = shlex.split(text.replace("[", " ").replace("]", " "))
    if words[0] == "make":
        return [f"no make target {words[1]!r}"] if words[1] not in make_targets() else []
    argv, rest = program(words)
    if argv[-1].endswith(".py") and not (REPO / argv[-1]).is_file():
        return [f"no script {argv[-1]}"]
    code, usage = help_of(*argv)
    if code != 0:
        return [f"{shlex.join(argv)} --help exited {code}: {usage[-300:]}"]
    listed = SUBCOMMANDS.search(usage)
    if listed and rest and not rest[0].startswith("-"):
        if rest[0] not in listed[1].split(","):
            return [f"{words[0]}: no subcommand {rest[0]!r} (has {listed[1]})"]
        code, usage = help_of(*argv, rest[0])
        if code != 0:
            return [f"{shlex.join(argv)} {rest[0]} --help exited {code}: {usage[-300:]}"]
    return [f"no option {option} (in {shlex.join(argv[-1:] + rest[:1])} --help)"
            for option in OPTION.findall(text) if option not in OPTION.findall(usage)]


def test_the_documents_quote_commands_inline():
    """The scan finds the launcher, make, module and script commands of the prose."""
    found = {command.text for command in inline_commands()}
    assert {"make demo", "swarmtrack up --no-standby", "make results-speed PARTS=soak"} <= found
    assert any(text.startswith(".venv/bin/python -m swarmtrack_eval") or text.startswith("python -m swarmtrack_eval")
               for text in found)
    assert any(text.startswith(".venv/bin/python docs/") for text in found)


def test_every_inline_command_exists():
    problems = [f"{command.where}: `{command.text}`: {problem}"
                for command in inline_commands() for problem in problems_of(command.text)]
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("text, problem", [
    ("swarmtrack up --detector 2", "no option --detector"),
    ("swarmtrack upp", "no subcommand 'upp'"),
    ("make docz", "no make target 'docz'"),
    ("python -m swarmtrack_eval run --seed 5", "no option --seed"),
    (".venv/bin/python docs/no_such_script.py", "no script docs/no_such_script.py"),
])
def test_a_wrong_command_is_named(text, problem):
    """Each kind of mistake is caught, in prose and in a table cell, with its line."""
    markdown = f"Run `{text}` first.\n\n| a | b |\n|---|---|\n| x | `{text}` |\n"
    commands = inline_commands_of(markdown, "x.md")
    assert [(c.line, c.text) for c in commands] == [(1, text), (5, text)]
    assert any(problem in p for p in problems_of(text)), problems_of(text)
