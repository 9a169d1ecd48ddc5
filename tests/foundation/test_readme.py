"""README's two commands are the ones CI and users run."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## The two commands", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```bash\n(.+?)\n```", section)


def test_readme_has_exactly_two_commands() -> None:
    cmds = readme_commands()
    assert len(cmds) == 2
    assert cmds[0].endswith("eyegrasp demo")
    assert "pytest" in cmds[1]


def test_ci_runs_the_readme_test_command() -> None:
    ci = (ROOT / ".ci" / "run").read_text()
    test_cmd = readme_commands()[1]
    assert [line.strip() for line in ci.splitlines()].count(test_cmd) == 1
    assert 'if [ "$rc" = 5 ]' in ci  # "no tests collected" is a failure


def test_cli_knows_the_documented_commands() -> None:
    from eyegrasp.cli import COMMANDS

    assert {"demo", "up", "down", "status", "logs", "collect", "eval", "train", "calibrate",
            "controller"} <= set(COMMANDS)
