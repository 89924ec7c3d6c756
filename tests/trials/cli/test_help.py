"""What ``trial --help``, ``trial COMMAND --help``, ``--version`` and shell completion say."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from importlib import metadata

import pytest
from typer.testing import CliRunner

from trials.cli import app

runner = CliRunner()

COMMANDS = (
    "record", "plans", "demo", "analyse", "compare", "info", "report", "identify", "view",
    "replay", "emulate", "regress", "repair", "export", "batch", "query", "campaign", "sweep",
    "stability", "robustness",
)  # fmt: skip


def _help(*args: str, columns: int = 200) -> str:
    result = runner.invoke(app, [*args, "--help"], env={"COLUMNS": str(columns)})
    assert result.exit_code == 0, result.output
    return result.stdout


def test_every_command_is_listed_and_tested_here() -> None:
    listed = re.findall(r"^│ (\w+) ", _help(), flags=re.MULTILINE)
    assert tuple(listed) == COMMANDS


@pytest.mark.parametrize("command", ("", *COMMANDS))
def test_no_python_type_after_an_option(command: str) -> None:
    text = _help(*([command] if command else []))
    assert not re.search(r"<(bool|str|int|float|path|list\[[^\]]*\]|[a-z]+\|[a-z|]+)>", text), text
    for line in text.splitlines():  # a flag shows nothing between its name and its help
        if "--help " in line:
            assert re.search(r"--help\s{2,}Show this message", line), line


@pytest.mark.parametrize("command", COMMANDS)
def test_arguments_are_named_in_upper_case(command: str) -> None:
    text = _help(command)
    usage = next(line for line in text.splitlines() if "Usage:" in line)
    assert "{" not in usage and "}" not in usage, usage
    words = usage.split("[OPTIONS]", 1)[1].split()
    assert all(w.strip("[].") == w.strip("[].").upper() for w in words), usage


def test_usage_lines_of_the_commands_with_arguments() -> None:
    usages = {
        c: next(ln for ln in _help(c).splitlines() if "Usage:" in ln).split() for c in COMMANDS
    }
    assert usages["analyse"][-1] == "LOG" and usages["replay"][-1] == "LOG"
    assert usages["compare"][-1] == "LOGS..." and usages["view"][-1] == "LOGS..."
    assert usages["regress"][-1] == "[FOLDER]"  # optional: in brackets


def test_choices_and_types_read_as_click_names() -> None:
    text = _help("record")
    assert re.search(r"--source\s+\[sim\|can\]", text)
    assert re.search(r"--speed\s+FLOAT", text) and re.search(r"--seed\s+INTEGER", text)
    assert re.search(r"--set\s+TEXT", text) and re.search(r"--output\s+-o\s+PATH", text)
    assert re.search(r"--connect\s+URL", text)


def test_docstring_paragraphs_wrap_at_the_terminal_not_the_source() -> None:
    wide = _help("analyse", columns=200)
    # one source paragraph of three lines: on a wide terminal, one line
    assert re.search(r"Steps and settling, .* in a table with pass/warn/fail marks\. Exit 0", wide)
    narrow = _help("analyse", columns=60)
    assert max(len(line) for line in narrow.splitlines()) <= 60
    assert "pass/warn/fail" in narrow


def test_force_is_one_flag_everywhere() -> None:
    for command in ("view", "replay", "analyse", "record", "repair"):
        assert "--no-force" not in _help(command), command


def test_version_is_the_package_metadata() -> None:
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.stdout.strip() == f"trial {metadata.version('trial')}"


def test_version_from_the_console_script() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "trials", "--version"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0 and proc.stderr == ""
    assert proc.stdout == f"trial {metadata.version('trial')}\n"


def _complete(line: str) -> set[str]:
    """What bash completion offers for the last word of ``line``: bash asks the program
    itself (click's protocol), the env var naming the shell, COMP_WORDS / COMP_CWORD the
    line being completed."""
    words = line.split(" ")
    env = {
        **os.environ,
        "_TRIAL_COMPLETE": "complete_bash",
        "COMP_WORDS": line,
        "COMP_CWORD": str(len(words) - 1),
    }
    proc = subprocess.run(
        [sys.executable, "-m", "trials"], env=env, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    return set(proc.stdout.split())


def test_shell_completion_completes_commands_options_and_plans() -> None:
    assert _complete("trial re") == {"record", "replay", "regress", "repair", "report"}
    assert _complete("trial record --sou") == {"--source"}
    assert _complete("trial record --source ") == {"sim", "can"}
    assert _complete("trial record --plan paper-fig4") == {"paper-fig4"}
    assert _complete("trial record --plan paper-fig2-") == {
        "paper-fig2-compliance",
        "paper-fig2-pure",
        "paper-fig2-slow-motor",
    }
    assert _complete("trial plans theo") == {"theorem2", "theorem2-above"}


def test_completion_options_are_offered() -> None:
    text = _help()
    assert "--install-completion" in text and "--show-completion" in text


def test_a_usage_error_points_at_the_command_s_help() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "trials", "analyse", "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == "error: Option '--json' requires an argument. (trial analyse --help)\n"
