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


# The subcommands' helps in one child (each `python -m studio NAME --help` was a process of its own, 17 imports of
# the CLI): the child goes through main(argv) as `python -m studio` does, and a help that crashed or printed
# nothing would show in its lines as in its own process.
HELPS = """
import contextlib, io, json, sys
from studio.cli import main
out = {}
for name in sys.argv[1:]:
    buf, code = io.StringIO(), None
    with contextlib.redirect_stdout(buf):
        try:
            code = main([name, "--help"])
        except SystemExit as done:
            code = done.code
    out[name] = [code, buf.getvalue()]
print(json.dumps(out))
"""


def test_help_runs_for_the_command_and_each_subcommand():
    import json

    _, choices = _subcommands()
    top = subprocess.run([sys.executable, "-m", "studio", "--help"], capture_output=True, text=True, cwd=REPO)
    assert top.returncode == 0 and "State Studio" in top.stdout
    done = subprocess.run([sys.executable, "-c", HELPS, *choices], capture_output=True, text=True, cwd=REPO)
    assert done.returncode == 0, done.stderr
    helps = json.loads(done.stdout.splitlines()[-1])
    assert sorted(helps) == sorted(choices)
    for name, (code, text) in helps.items():
        assert code in (0, None), (name, code, done.stderr)
        assert text.startswith("usage: studio " + name), (name, text[:200])
