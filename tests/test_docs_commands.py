"""The documentation is a specification too: every command it shows works, and every link it has leads somewhere.

What these tests pin:

- every ``astroclimb ...`` command in a fenced code block of README.md or docs/*.md is accepted by the
  CLI's own argparse parser (``controller.cli.build_parser``): its subcommands exist, its flags exist,
  its values have the right types and choices. Nothing walks: ``parse_args`` only reads the argv;
- the ``--help`` of that subcommand lists every flag the documented command uses (no hidden flag is
  documented as if it were public);
- a documented ``--fault`` is one the fault grammar accepts (and, on ``sim``, one the world can inject);
  a documented ``--config controller/...`` file exists;
- the cheap ones run for real (``model``, ``check-config`` on a shipped config) and exit 0;
- an ``astroclimb ...`` command quoted inline in the prose names a real subcommand and real flags;
- the README stays a front page: under 6 KB, opening with the two commands (install and walk; install and
  test, the line ``.ci/run`` runs), naming every subcommand, linking every docs page;
- every relative link and image in README.md and docs/*.md points at a file that exists, and every
  ``#anchor`` at a heading of that file.

A failing case is named by its file and line (``docs/hil.md:17``). Extraction rules: lines of a
``console`` block count only after a ``$`` prompt (the rest is output); a line ending in ``\\`` goes on
the next line; ``#`` starts a comment; a line is cut at ``&&``, ``||``, ``|`` and ``;``, and each piece
that starts with ``astroclimb`` is a command (``pip install -e . && astroclimb sim`` -> ``astroclimb sim``).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOC_FILES: tuple[Path, ...] = (README, *sorted((ROOT / "docs").glob("*.md")))

README_MAX_BYTES = 6000
FIRST_BLOCK = (
    "pip install -e '.[sim]' && astroclimb sim --cycles 5         # install, then walk HubRobo on the simulated asteroid",
    "pip install -e '.[test]' && python3 -m pytest                # install, then run the whole test suite",
)
SHELL_SEPARATORS = {"&&", "||", "|", ";", "&"}
# commands cheap enough to run for real (each well under a second or two): the top-level subcommand
RUN_FOR_REAL = {"model", "check-config"}

FENCE = re.compile(r"^\s*(```+|~~~+)\s*([\w+-]*)")
INLINE_CODE = re.compile(r"`([^`\n]+)`")
LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")


@dataclass(frozen=True)
class Documented:
    """One documented command: where it is, the line as written, and its argv after ``astroclimb``."""

    path: Path
    line: int
    text: str
    argv: tuple[str, ...]

    @property
    def where(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"


def rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def fenced_blocks(path: Path) -> list[tuple[str, list[tuple[int, str]]]]:
    """The fenced code blocks of a markdown file: (language, [(line number, line), ...])."""
    blocks: list[tuple[str, list[tuple[int, str]]]] = []
    fence: str | None = None
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        m = FENCE.match(line)
        if fence is None:
            if m:
                fence = m.group(1)[0] * 3
                blocks.append((m.group(2).lower(), []))
        elif m and line.strip().startswith(fence) and not m.group(2):
            fence = None
        else:
            blocks[-1][1].append((number, line))
    return blocks


def prose(path: Path) -> str:
    """The file without its fenced code blocks (line count kept: a block's lines become empty)."""
    inside = {n for _, lines in fenced_blocks(path) for n, _ in lines}
    out = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        out.append("" if number in inside or FENCE.match(line) else line)
    return "\n".join(out)


def shell_tokens(text: str) -> list[str]:
    """``text`` split as a POSIX shell would (quotes, ``#`` comments), operators as their own tokens."""
    lexer = shlex.shlex(text, posix=True, punctuation_chars=True)
    lexer.whitespace_split = True
    return list(lexer)


def astroclimb_argvs(text: str) -> list[tuple[str, ...]]:
    """The argv (after ``astroclimb``) of each ``astroclimb`` command on one shell line."""
    pieces: list[list[str]] = [[]]
    for token in shell_tokens(text):
        if token in SHELL_SEPARATORS:
            pieces.append([])
        else:
            pieces[-1].append(token)
    return [tuple(p[1:]) for p in pieces if p and p[0] == "astroclimb"]


def documented_commands() -> list[Documented]:
    """Every ``astroclimb`` command in the fenced code of README.md and docs/*.md, in file order."""
    found: list[Documented] = []
    for path in DOC_FILES:
        for language, lines in fenced_blocks(path):
            pending: tuple[int, str] | None = None
            for number, raw in lines:
                line = raw.strip()
                if pending is not None:
                    start, head = pending
                    number, line, pending = start, head + " " + line, None
                if line.endswith("\\"):
                    pending = (number, line[:-1].rstrip())
                    continue
                if language == "console":
                    if not line.startswith("$ "):
                        continue  # output, not a command
                    line = line[2:].strip()
                if not line or line.startswith("#"):
                    continue
                for argv in astroclimb_argvs(line):
                    found.append(Documented(path, number, line, argv))
    return found


def inline_commands() -> list[Documented]:
    """Every inline ``astroclimb ...`` code span of the prose (outside fenced blocks)."""
    found: list[Documented] = []
    for path in DOC_FILES:
        for number, line in enumerate(prose(path).splitlines(), start=1):
            for span in INLINE_CODE.findall(line):
                span = span.strip()
                if span.startswith("astroclimb ") or span == "astroclimb":
                    for argv in astroclimb_argvs(span):
                        found.append(Documented(path, number, span, argv))
    return found


COMMANDS = documented_commands()
INLINE = inline_commands()


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    from controller.cli import build_parser

    return build_parser()


def subparsers_of(p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def command_path(parser: argparse.ArgumentParser, argv: tuple[str, ...]) -> tuple[list[str], argparse.ArgumentParser]:
    """The leading subcommand words of ``argv`` (``bench loop``, ``hil emulate``) and their parser."""
    path: list[str] = []
    current = parser
    for word in argv:
        sub = subparsers_of(current)
        if word not in sub:
            break
        path.append(word)
        current = sub[word]
    return path, current


def flags_of(argv: tuple[str, ...]) -> list[str]:
    return [t.split("=", 1)[0] for t in argv if t.startswith("--")]


def parse(parser: argparse.ArgumentParser, argv: list[str]) -> tuple[argparse.Namespace | None, int | None, str]:
    """``parser.parse_args(argv)`` without exiting: (namespace or None, exit code or None, what it printed)."""
    out = io.StringIO()
    try:
        with contextlib.redirect_stderr(out), contextlib.redirect_stdout(out):
            return parser.parse_args(argv), None, out.getvalue()
    except SystemExit as exc:
        return None, int(exc.code or 0), out.getvalue()


def ids(items: list[Documented]) -> list[str]:
    return [f"{d.where} astroclimb {' '.join(d.argv)}"[:120] for d in items]


def test_the_docs_show_commands() -> None:
    """The extraction finds the docs' commands: a guard against a rule that silently matches nothing."""
    assert len(COMMANDS) >= 40, [d.where for d in COMMANDS]
    assert {d.path for d in COMMANDS} >= {README, ROOT / "docs" / "hil.md", ROOT / "docs" / "watching.md"}
    assert ("sim", "--cycles", "5") in {d.argv for d in COMMANDS if d.path == README}


@pytest.mark.parametrize("doc", COMMANDS, ids=ids(COMMANDS))
def test_documented_command_parses(doc: Documented, parser: argparse.ArgumentParser) -> None:
    """The CLI's parser accepts the documented argv as written: subcommands, flags, types and choices."""
    path, _ = command_path(parser, doc.argv)
    assert path, f"{doc.where}: `astroclimb {' '.join(doc.argv)}` names no subcommand"
    args, code, printed = parse(parser, list(doc.argv))
    assert code is None, f"{doc.where}: `{doc.text}` is refused by the CLI:\n{printed}"
    assert args is not None and hasattr(args, "func")


@pytest.mark.parametrize("doc", COMMANDS, ids=ids(COMMANDS))
def test_documented_command_help_lists_its_flags(doc: Documented, parser: argparse.ArgumentParser) -> None:
    """``astroclimb <subcommand> --help`` works and lists every flag the documented command uses."""
    path, _ = command_path(parser, doc.argv)
    _, code, text = parse(parser, [*path, "--help"])
    assert code == 0, f"{doc.where}: `astroclimb {' '.join(path)} --help` failed:\n{text}"
    missing = [f for f in flags_of(doc.argv) if f not in re.findall(r"--[\w-]+", text)]
    assert not missing, f"{doc.where}: `astroclimb {' '.join(path)} --help` does not list {missing}"


@pytest.mark.parametrize("doc", [d for d in COMMANDS if "--fault" in d.argv or "--config" in d.argv],
                         ids=ids([d for d in COMMANDS if "--fault" in d.argv or "--config" in d.argv]))
def test_documented_faults_and_configs_are_real(doc: Documented, parser: argparse.ArgumentParser) -> None:
    """A documented ``--fault`` is valid in the fault grammar (on ``sim``: a world fault); a documented
    ``--config controller/...`` is a shipped file."""
    args, code, printed = parse(parser, list(doc.argv))
    assert code is None, printed
    for text in getattr(args, "fault", None) or []:
        from sim.faults import WORLD_KINDS, parse_fault

        spec = parse_fault(text)  # FaultError (with the reason) when malformed
        if doc.argv[0] == "sim":
            assert spec.kind in WORLD_KINDS, f"{doc.where}: sim injects only {WORLD_KINDS}, not {text!r}"
    config = str(getattr(args, "config", "") or "")
    if "--config" in doc.argv and config.startswith("controller/"):
        assert (ROOT / config).is_file(), f"{doc.where}: {config} does not exist"


RUNNABLE = sorted({d.argv: d for d in COMMANDS
                   if d.argv and d.argv[0] in RUN_FOR_REAL
                   and all((ROOT / v).is_file() for k, v in zip(d.argv, d.argv[1:]) if k == "--config")}.values(),
                  key=lambda d: d.where)


@pytest.mark.slow
@pytest.mark.parametrize("doc", RUNNABLE, ids=ids(RUNNABLE))
def test_cheap_documented_command_runs(doc: Documented) -> None:
    """The cheap documented commands (the robot model, checking a shipped config) run and exit 0."""
    done = subprocess.run([sys.executable, "-m", "controller.cli", *doc.argv], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, f"{doc.where}: `{doc.text}` exited {done.returncode}:\n{done.stderr}"
    assert done.stdout.strip(), f"{doc.where}: `{doc.text}` printed nothing"


@pytest.mark.parametrize("doc", INLINE, ids=ids(INLINE))
def test_inline_command_names_real_subcommands_and_flags(doc: Documented, parser: argparse.ArgumentParser) -> None:
    """An ``astroclimb ...`` quoted in the prose names a real subcommand, its flags are that subcommand's,
    and one with flags (an example, like the README table's) is accepted by the parser as written."""
    path, sub = command_path(parser, doc.argv)
    assert path or not doc.argv, f"{doc.where}: `{doc.text}`: no such subcommand"
    known = {s for a in sub._actions for s in a.option_strings}
    missing = [f for f in flags_of(doc.argv) if f not in known]
    assert not missing, f"{doc.where}: `{doc.text}`: astroclimb {' '.join(path)} has no {missing}"
    if flags_of(doc.argv):
        _, code, printed = parse(parser, list(doc.argv))
        assert code is None, f"{doc.where}: `{doc.text}` is refused by the CLI:\n{printed}"


SCENARIOS = [(path, lines[0][0], "\n".join(line for _, line in lines)) for path in DOC_FILES
             for language, lines in fenced_blocks(path) if language == "toml" and any("[[fault]]" in l for _, l in lines)]


@pytest.mark.parametrize("path,number,text", SCENARIOS, ids=[f"{rel(p)}:{n}" for p, n, _ in SCENARIOS])
def test_documented_fault_scenario_loads(path: Path, number: int, text: str, tmp_path: Path) -> None:
    """A ``[[fault]]`` scenario shown in the docs is one ``--scenario`` loads (kinds, devices, times valid)."""
    from sim.faults import load_scenario

    file = tmp_path / "faults.toml"
    file.write_text(text)
    assert load_scenario(file), f"{rel(path)}:{number}: the scenario holds no fault"


def test_readme_is_a_front_page() -> None:
    """README.md stays under 6 KB: what astroclimb is, the two commands, the picture, the commands, links."""
    size = len(README.read_bytes())
    assert size < README_MAX_BYTES, f"README.md is {size} bytes; move detail to docs/"


def test_readme_opens_with_the_two_commands() -> None:
    """The README's first fenced block is exactly the two commands (install and walk; install and test),
    and ``.ci/run`` runs the second, so the README's test command is the CI's."""
    language, lines = fenced_blocks(README)[0]
    assert language == "bash"
    assert tuple(line for _, line in lines) == FIRST_BLOCK
    assert lines[0][0] <= 4, "the commands are on the README's first lines"
    assert "-e '.[test]' && python3 -m pytest" in (ROOT / ".ci" / "run").read_text()


def test_readme_names_every_subcommand_and_links_every_docs_page(parser: argparse.ArgumentParser) -> None:
    """The README's command table names every subcommand the CLI has, and links every page of docs/."""
    text = README.read_text()
    table = {m.group(1) for m in re.finditer(r"^\| `([\w -]+)` \|", text, re.M)}
    missing = sorted(set(subparsers_of(parser)) - table)
    assert not missing, f"README.md's command table lacks {missing}"
    linked = {(README.parent / t.split("#")[0]).resolve() for t in LINK.findall(prose(README))}
    unlinked = [rel(p) for p in DOC_FILES[1:] if p.resolve() not in linked]
    assert not unlinked, f"README.md links no {unlinked}"


def github_anchor(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, markup and punctuation dropped, spaces as hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading).lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    return {github_anchor(m.group(2)) for line in prose(path).splitlines() if (m := HEADING.match(line))}


LINKS = [(path, number, target) for path in DOC_FILES
         for number, line in enumerate(prose(path).splitlines(), start=1)
         for target in LINK.findall(INLINE_CODE.sub("", line))
         if not re.match(r"^[a-z][a-z0-9+.-]*:", target)]


@pytest.mark.parametrize("path,number,target", LINKS, ids=[f"{rel(p)}:{n} {t}" for p, n, t in LINKS])
def test_relative_link_points_at_a_file(path: Path, number: int, target: str) -> None:
    """A relative link or image leads to a file of the repository (and its ``#anchor`` to a heading there)."""
    file_part, _, anchor = target.partition("#")
    dest = (path.parent / file_part).resolve() if file_part else path
    assert dest.exists(), f"{rel(path)}:{number}: {target} -> {dest} does not exist"
    assert ROOT in dest.parents or dest == ROOT, f"{rel(path)}:{number}: {target} leaves the repository"
    if anchor and dest.suffix == ".md":
        assert anchor in anchors(dest), f"{rel(path)}:{number}: {target}: no heading #{anchor} in {rel(dest)}"


def test_the_docs_have_links() -> None:
    """The link check finds the docs' links: a guard against a pattern that silently matches nothing."""
    assert len(LINKS) >= 20
    assert any(t == "docs/compare.png" for p, _, t in LINKS if p == README)
