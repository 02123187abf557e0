import subprocess
import sys
from pathlib import Path

from studio.cli import build_parser

REPO = Path(__file__).resolve().parents[1]


def _subcommands():
    parser = build_parser()
    action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return action, action.choices


def test_every_subcommand_says_what_it_does_in_one_line():
    action, choices = _subcommands()
    helps = {c.dest: c.help for c in action._choices_actions}
    assert {"new", "prompts"} <= set(choices)
    for name in choices:
        text = helps.get(name)
        assert text and "\n" not in text and len(text) < 100, f"`studio {name}` needs a one-line help"
        assert text.endswith("."), f"`studio {name}` help should be a sentence: {text!r}"


def test_help_runs_for_the_command_and_each_subcommand():
    _, choices = _subcommands()
    top = subprocess.run([sys.executable, "-m", "studio", "--help"], capture_output=True, text=True, cwd=REPO)
    assert top.returncode == 0 and "State Studio" in top.stdout
    for name in choices:
        out = subprocess.run(
            [sys.executable, "-m", "studio", name, "--help"], capture_output=True, text=True, cwd=REPO
        )
        assert out.returncode == 0, (name, out.stderr)
        assert out.stdout.startswith("usage: studio " + name)
