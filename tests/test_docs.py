"""The documentation's commands exist: every `jaxcuts ...` command line in README.md and docs/*.md
names a real subcommand (and benchmark), and each `--option` it uses is one that command accepts.
Cheap: each subcommand is asked for its `--help`, in process; nothing renders."""

import re
from pathlib import Path

import pytest

from jaxcuts import cli

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

# A command starts a code line or follows a shell separator, after optional VAR=value and taskset.
_COMMAND = re.compile(r"(?:^|&&|;|\|\||\$ )\s*(?:[A-Z_]+=\S*\s+)*(?:taskset\s+-c\s+\S+\s+)?jaxcuts\s+(.*?)(?=&&|;|$)")
_OPTION = re.compile(r"(?<![\w-])(--[a-z][a-z0-9-]*)")


def code_texts(text: str):
    """Lines of fenced code blocks, then inline code spans of the prose."""
    prose, fenced, inside = [], [], False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            inside = not inside
            continue
        (fenced if inside else prose).append(line)
    yield from fenced
    for span in re.findall(r"`([^`\n]+)`", "\n".join(prose)):
        yield span


def doc_commands():
    """(file, command words after `jaxcuts`) for every command line of the docs."""
    found = []
    for path in DOCS:
        for code in code_texts(path.read_text()):
            for m in _COMMAND.finditer(code.strip()):
                found.append((path.name, m.group(1).strip()))
    return found


def _help(argv, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        cli.main([*argv, "--help"])
    out = capsys.readouterr()
    assert e.value.code == 0, f"jaxcuts {' '.join(argv)} --help: exit {e.value.code}: {out.err.strip()}"
    return out.out


def check_command(words: str, capsys) -> list[str]:
    """The problems of one documented command line (an empty list when it is fine)."""
    tokens = words.split()
    if not tokens or tokens[0].startswith("-"):
        return []  # `jaxcuts --help`, `jaxcuts --version`
    cli._register_extra()
    commands = ("render", "bench", *cli._EXTRA_COMMANDS)
    problems = []
    for sub in tokens[0].split("|"):
        if sub not in commands:
            problems.append(f"unknown subcommand {sub!r}")
            continue
        targets = [[sub]]
        if sub == "bench":
            names = tokens[1].strip("[]").split("|") if len(tokens) > 1 else []
            if not names or names[0] in ("NAME", "..."):
                targets = []
            else:
                bad = [n for n in names if n not in cli._BENCHES]
                problems += [f"unknown benchmark {n!r}" for n in bad]
                targets = [["bench", n] for n in names if n not in bad]
        for argv in targets:
            try:
                text = _help(argv, capsys)
            except AssertionError as e:
                problems.append(str(e))
                continue
            for opt in _OPTION.findall(words):
                if opt not in ("--help",) and opt not in text:
                    problems.append(f"jaxcuts {' '.join(argv)}: no option {opt}")
    return problems


def test_the_docs_have_commands():
    cmds = doc_commands()
    subs = {w.split()[0] for _, w in cmds if w}
    assert len(cmds) >= 10 and {"render", "bench"} <= subs, cmds


@pytest.mark.parametrize("where,words", doc_commands(), ids=lambda v: v if len(v) < 40 else v[:40])
def test_documented_command_exists(where, words, capsys):
    assert check_command(words, capsys) == [], f"{where}: jaxcuts {words}"


def test_a_renamed_command_or_option_is_caught(capsys):
    assert check_command("nosuch scenes/x.toml", capsys) == ["unknown subcommand 'nosuch'"]
    assert check_command("bench table3 --width 8", capsys) == ["unknown benchmark 'table3'"]
    assert check_command("render scenes/cornell.toml --no-such-flag 1", capsys) == [
        "jaxcuts render: no option --no-such-flag"]
    assert check_command("render scenes/cornell.toml -o x.png --width 8", capsys) == []


def test_the_readme_commands_come_first_and_ci_runs_the_second():
    """The two set-up commands open the README, and `.ci/run` runs the second one exactly."""
    lines = (ROOT / "README.md").read_text().splitlines()
    block = lines[lines.index("```bash") + 1:][:2]
    assert block[0].startswith("python3 -m venv .venv && ") and "jaxcuts render scenes/temple.toml" in block[0]
    assert block[1].endswith("python -m pytest -q")
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert block[1] in ci


def test_no_diary_in_the_docs():
    for path in DOCS:
        text = path.read_text()
        assert not re.search(r"\bsessions?\b", text, re.I), f"{path.name} mentions a session"
        assert "DESIGN.md" not in text.replace("docs/design.md", ""), f"{path.name} points at DESIGN.md"
