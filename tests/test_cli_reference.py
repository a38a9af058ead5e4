"""The docs against the CLI itself: in docs/commands.md every command has its synopsis, every
option a synopsis names exists, every option is named there (or on the page that documents it),
and every option has a help text; anywhere in docs/ and the README, ``mkdata CMD ... --option``
names an option CMD has."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import typer

from mkdata.cli import app

DOCS = Path(__file__).resolve().parents[1] / "docs"
OPTION = re.compile(r"(?<![\w-])(--[a-z][a-z0-9-]*|-[a-z])(?![\w])")
#: options the synopses leave to a sentence or another page: the block's first comment says
#: that every compute command takes --threads; docs/flame.md documents the FLAME backend
ELSEWHERE = {"--threads": "commands.md", "--face-model": "flame.md", "--flame-dir": "flame.md"}


def _synopses() -> dict[str, str]:
    """{"model fit": the text of its synopsis (first line and continuation lines)} from the
    first code block of docs/commands.md, comments removed."""
    block = (DOCS / "commands.md").read_text().split("```")[1]
    out: dict[str, str] = {}
    name = None
    for line in block.splitlines():
        code = line.split("#")[0]
        if line.startswith("mkdata "):
            words = code.split()[1:]
            name = " ".join(w for w in words[:2] if re.fullmatch(r"[a-z][a-z-]*", w))
            out[name] = code
        elif line.startswith(" ") and code.strip() and name is not None:
            out[name] += " " + code
        else:
            name = None
    return out


def _commands() -> dict[str, object]:
    """{"model fit": its click command} for every command of the CLI."""
    found: dict[str, object] = {}

    def walk(command, path):
        if hasattr(command, "commands"):
            for name, sub in command.commands.items():
                walk(sub, [*path, name])
        else:
            found[" ".join(path)] = command

    walk(typer.main.get_command(app), [])
    return found


def _options(command) -> set[str]:
    """Every form of every parameter of a command: --resume and --no-resume, -o and --output."""
    return {form for param in command.params for form in (*param.opts, *param.secondary_opts)}


COMMANDS = _commands()
SYNOPSES = _synopses()


def test_the_synopses_are_found():
    assert len(SYNOPSES) >= 20
    assert "model fit" in SYNOPSES and "eval removal" in SYNOPSES and "run" in SYNOPSES


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_each_command_is_in_the_reference_as_it_is(name):
    command = COMMANDS[name]
    synopsis = SYNOPSES.get(name)
    assert synopsis, f"docs/commands.md has no synopsis of mkdata {name}"
    named = set(OPTION.findall(synopsis))
    unknown = sorted(named - _options(command))
    assert not unknown, f"docs/commands.md names {unknown} for mkdata {name}, which has none"
    for param in command.params:
        if param.param_type_name != "option":
            continue
        forms = set(param.opts) | set(param.secondary_opts)
        assert param.help, f"mkdata {name} {param.opts[0]} has no help text"
        if forms & named:
            continue
        page = next((ELSEWHERE[f] for f in forms if f in ELSEWHERE), None)
        assert page is not None, f"mkdata {name} {param.opts[0]} is not in docs/commands.md"
        assert any(f in (DOCS / page).read_text() for f in forms), (name, page)


def _mentions():
    """(page:line, command name, the text after it) for every ``mkdata CMD ...`` on a line of
    docs/ and the README, up to the end of its code span or another program's command."""
    pages = [*sorted(DOCS.glob("*.md")), DOCS.parent / "README.md"]
    for page in pages:
        for number, line in enumerate(page.read_text().splitlines(), 1):
            for match in re.finditer(r"mkdata ((?:[a-z][a-z-]* ?){1,2})([^`\n]*)", line):
                words = match.group(1).split()
                name = next((n for n in (" ".join(words[:2]), words[0]) if n in COMMANDS), None)
                if name is None:
                    continue
                rest = " ".join(words[len(name.split()) :]) + " " + match.group(2)
                rest = re.split(r"\s(?:python|pip|make|ls|\|)\s", rest)[0]
                yield f"{page.name}:{number}", name, rest


def test_every_option_the_pages_give_a_command_is_one_it_has():
    mentions = list(_mentions())
    assert len(mentions) > 100  # the pages do show the commands with their options
    wrong = []
    for where, name, rest in mentions:
        options = _options(COMMANDS[name])
        wrong += [f"{where}: mkdata {name} {o}" for o in OPTION.findall(rest) if o not in options]
    assert not wrong, wrong
