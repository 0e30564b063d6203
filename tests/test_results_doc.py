"""docs/results.md against the code: every command it quotes must be one the CLI accepts, every
figure it shows must exist and be shown once, and the document stays short enough to read.

Each check returns its problems, so that :func:`test_the_checks_catch_a_drift` can show that a
mutilated document fails them.
"""

from __future__ import annotations

import pathlib
import re
import shlex

from smdob.cli.args import parser

ROOT = pathlib.Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
DOC = (DOCS / "results.md").read_text(encoding="utf-8")
MAX_LINES = 400


def commands(doc: str) -> list[str]:
    """Every ``smdob ...`` command: whole lines of code blocks, and inline code spans that begin
    with ``smdob`` and name a subcommand.  ``...`` in an inline span marks an elided part: such
    a span is not a whole command."""
    found, fenced = [], False
    for line in doc.splitlines():
        if line.startswith("```"):
            fenced = not fenced
            continue
        if fenced and line.startswith("smdob "):
            found.append(line.strip())
    text = re.sub(r"```.*?```", "", doc, flags=re.S).replace("\n", " ")
    for span in re.findall(r"`(smdob [^`]+)`", text):
        if "..." not in span:
            found.append(span)
    return found


def bad_commands(doc: str) -> list[str]:
    """The quoted commands the CLI's parser refuses.  A bare ``smdob NAME`` names a command
    in prose: only its name is checked."""
    problems = []
    names = _subcommands()
    for command in commands(doc):
        argv = shlex.split(command)[1:]
        if len(argv) == 1 and not argv[0].startswith("-"):
            if argv[0] not in names:
                problems.append(command)
            continue
        try:
            parser().parse_args(argv)
        except SystemExit:
            problems.append(command)
    return problems


def _subcommands() -> set[str]:
    sub = next(a for a in parser()._actions if a.dest == "command")
    return set(sub.choices)


def bad_figures(doc: str) -> list[str]:
    """Images that are missing, shown twice, or in docs/figures but never shown."""
    shown = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", doc)
    problems = [f"{p}: shown {shown.count(p)} times" for p in sorted(set(shown)) if shown.count(p) > 1]
    problems += [f"{p}: no such file" for p in shown if not (DOCS / p).is_file()]
    drawn = {f"figures/{f.name}" for f in (DOCS / "figures").glob("*.png")}
    problems += [f"{p}: never shown" for p in sorted(drawn - set(shown))]
    return problems


def too_long(doc: str) -> list[str]:
    n = len(doc.splitlines())
    return [f"{n} lines, more than {MAX_LINES}"] if n > MAX_LINES else []


def test_every_quoted_command_parses():
    assert commands(DOC), "the document quotes no command"
    assert bad_commands(DOC) == []


def test_every_figure_is_shown_once():
    assert bad_figures(DOC) == []


def test_the_document_is_short():
    assert too_long(DOC) == []


def test_the_checks_catch_a_drift(capsys):
    assert bad_commands(DOC + "\n`smdob sim scenarios/paper.toml --no-such-option`\n")
    assert bad_commands(DOC + "\n```bash\nsmdob bench --restrat\n```\n")
    assert bad_commands(DOC + "\nas `smdob simulate` does\n")
    first = re.search(r"!\[[^\]]*\]\([^)]+\)", DOC).group(0)
    assert bad_figures(DOC + "\n" + first + "\n")
    assert bad_figures(DOC.replace(first, ""))
    assert bad_figures(DOC + "\n![x](figures/missing.png)\n")
    assert too_long(DOC + "\n" * MAX_LINES)
    capsys.readouterr()  # argparse's messages for the refused commands
