"""The documentation is true to the code: its commands exist, their options are theirs, its links resolve.

- Every ``python -m X`` of the project (``sitl``, ``autopilot``, ``bench``) and every
  ``gcs_scripts/*.py`` named in README.md or docs/*.md exists, and its ``--help`` runs (exit 0)
  quickly and without compiling numba kernels or designing a gain schedule (it runs with an empty
  cache, which must stay empty).
- Every ``--option`` written after such a command, in a code block or a code span, is an option
  of that command's ``--help``; the options tables of the emulator's and the campaigns' pages list
  exactly their program's options.
- README's tools table lists every command-line program of the project.
- Every relative link in README.md, docs/*.md and the provenance notes under params/ points to
  a file that exists (and, for a Markdown file, to a heading that exists).
- No user doc mentions ``../shared`` (data the project uses lives in ``params/``), development
  sessions or issue numbers, or a branch that does not exist.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import time
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
USER_DOCS = [README, *sorted((ROOT / "docs").glob("*.md"))]
LINKED_DOCS = USER_DOCS + sorted((ROOT / "params").rglob("*.md"))

#: command-line programs that are not for users, and why (everything else must be in README's tools table)
NOT_TOOLS = {
    "sitl.truth_writer": "the emulator's truth.csv writer process, started by sitl/loop.py",
    "autopilot.design.performance": "the same program as python -m autopilot.design.trim",
    "autopilot.campaign.replay": "documented as python -m autopilot.campaign replay",
}
#: subcommands a program takes as its first word
SUBCOMMANDS = {"autopilot.campaign": ("replay",)}
HELP_TIMEOUT_S = 60.0

_CMD = re.compile(r"(?:\bpython3?|\.venv/bin/python)\s+-m\s+((?:sitl|autopilot|bench)(?:\.\w+)*)"
                  r"|(?<![\w.-])((?:\./)?gcs_scripts/\w+\.py)")
_OPT = re.compile(r"(?<![\w-])(--[a-zA-Z][\w-]*)")
_FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.S | re.M)
_SPAN = re.compile(r"`([^`\n]+)`")
_DECLARED = re.compile(r"^\s+(?:-\w,?\s+)?(--[a-zA-Z][\w-]*)", re.M)     # an option line of argparse's help


def _rel(p: Path) -> str:
    return p.relative_to(ROOT).as_posix()


def _code(text: str) -> list[str]:
    """The code of a Markdown text: each command line of its fenced blocks (indented continuation
    lines joined to the line before) and each inline code span outside them."""
    out = []
    for block in _FENCE.findall(text):
        lines: list[str] = []
        for line in block.splitlines():
            if lines and line[:1].isspace() and line.strip() and not _CMD.search(line):
                lines[-1] += " " + line.strip()
            else:
                lines.append(line)
        out += lines
    out += _SPAN.findall(_FENCE.sub("", text))
    return out


def _commands(code: str):
    """``(tool, options)`` for every project command in one line of code; ``tool`` is
    ``(module or script, subcommand)``."""
    code = code.replace("\\|", "|")
    ms = list(_CMD.finditer(code))
    for m, nxt in zip(ms, ms[1:] + [None]):
        rest = code[m.end():nxt.start() if nxt else len(code)]
        rest = re.split(r"&&|;|\s#\s|\s#$", rest)[0]
        name = m.group(1) or m.group(2).removeprefix("./")
        words = rest.split()
        sub = words[0] if words and words[0] in SUBCOMMANDS.get(name, ()) else ""
        yield (name, sub), sorted(set(_OPT.findall(rest)))


def _documented() -> dict:
    """``{tool: {option: [doc, ...]}}`` over the user docs."""
    found: dict = {}
    for doc in USER_DOCS:
        for code in _code(doc.read_text(encoding="utf-8")):
            for tool, opts in _commands(code):
                d = found.setdefault(tool, {})
                for o in opts:
                    d.setdefault(o, set()).add(_rel(doc))
    return found


DOCUMENTED = _documented()


def _section(text: str, title: str) -> str:
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.S | re.M)
    assert m, f"README has no '## {title}' section"
    return m.group(1)


def _tools_table() -> set:
    rows = [r for r in _section(README.read_text(encoding="utf-8"), "Tools").splitlines() if r.startswith("|")]
    tools = set()
    for row in rows[2:]:
        first = re.split(r"(?<!\\)\|", row)[1]
        for code in _SPAN.findall(first):
            tools.update(t for t, _ in _commands(code))
    return tools


def _programs() -> set:
    """The project's command-line programs: modules run by ``python -m`` and the ground-station scripts."""
    progs = set()
    for pkg in ("sitl", "autopilot", "bench"):
        for f in (ROOT / pkg).rglob("*.py"):
            text = f.read_text(encoding="utf-8")
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__main__":
                progs.add(".".join(parts[:-1]))
            elif re.search(r'^if __name__ == "__main__":', text, re.M):
                progs.add(".".join(parts))
    progs.update(_rel(f) for f in (ROOT / "gcs_scripts").glob("*.py")
                 if re.search(r'^if __name__ == "__main__":', f.read_text(encoding="utf-8"), re.M))
    return progs - set(NOT_TOOLS)


@lru_cache(maxsize=None)
def _help(tool: tuple) -> tuple[int, str, float, list]:
    """Run ``TOOL --help``: (exit status, output, seconds, files written to a fresh cache: compiled
    kernels or designed gain schedules)."""
    name, sub = tool
    argv = [sys.executable, str(ROOT / name)] if name.endswith(".py") else [sys.executable, "-m", name]
    argv += [sub] if sub else []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, HYBRID_SITL_CACHE=cache, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                   COLUMNS="200", MPLBACKEND="Agg")
        env.pop("NUMBA_CACHE_DIR", None)
        t0 = time.monotonic()
        try:
            p = subprocess.run(argv + ["--help"], cwd=ROOT, env=env, capture_output=True, text=True,
                               timeout=HELP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            return -1, f"--help took more than {HELP_TIMEOUT_S:.0f} s (does it compile, or run?)", HELP_TIMEOUT_S, []
        compiled = [f.relative_to(cache).as_posix() for f in Path(cache).rglob("*") if f.is_file()]
        return p.returncode, p.stdout + p.stderr, time.monotonic() - t0, compiled


def test_the_docs_name_commands():
    assert ("sitl", "") in DOCUMENTED and len(DOCUMENTED) >= 15, sorted(DOCUMENTED)


@pytest.mark.parametrize("tool", sorted(DOCUMENTED), ids=lambda t: " ".join(filter(None, t)))
def test_documented_command_runs_its_help_and_has_the_options_shown(tool):
    name, _ = tool
    label = " ".join(filter(None, tool))
    if name.endswith(".py"):
        assert (ROOT / name).is_file(), f"{name} does not exist"
    code, out, seconds, written = _help(tool)
    assert code == 0, f"{label} --help exited {code}:\n{out[-2000:]}"
    assert not written, f"{label} --help compiled kernels or designed a schedule: {written[:5]}"
    assert seconds < 30.0, f"{label} --help took {seconds:.1f} s"
    offered = set(_DECLARED.findall(out))
    missing = {o: sorted(docs) for o, docs in DOCUMENTED[tool].items() if o not in offered}
    assert not missing, f"{label}: options in the docs but not in --help: {missing}"


#: option tables that document a program's every option: (doc, section) -> program
OPTION_TABLES = {("docs/emulator.md", "Command line"): ("sitl", ""),
                 ("docs/campaigns.md", "Command line"): ("autopilot.campaign", "")}


@pytest.mark.parametrize("where", sorted(OPTION_TABLES), ids=lambda w: f"{w[0]} {w[1]}")
def test_option_tables_are_the_help(where):
    """The options table of a program's page lists exactly the options of its ``--help``."""
    doc, title = where
    tool = OPTION_TABLES[where]
    rows = [r for r in _section((ROOT / doc).read_text(encoding="utf-8"), title).splitlines() if r.startswith("|")]
    table = {o for r in rows[2:] for o in _OPT.findall(re.split(r"(?<!\\)\|", r)[1])}
    code, out, _, _ = _help(tool)
    assert code == 0, out[-2000:]
    offered = set(_DECLARED.findall(out)) - {"--help"}
    assert not table - offered, f"{doc}: options not in {tool[0]} --help: {sorted(table - offered)}"
    assert not offered - table, f"{doc}, {title}: {tool[0]} --help offers options the table lacks: {sorted(offered - table)}"


def test_the_tools_table_lists_every_program():
    listed = {name for name, _ in _tools_table()}
    missing = sorted(_programs() - listed)
    assert not missing, f"README's tools table does not list {missing}"
    unknown = sorted(listed - _programs())
    assert not unknown, f"README's tools table lists {unknown}, which are not programs of the project"


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


@lru_cache(maxsize=None)
def _anchors(path: Path) -> set:
    text = _FENCE.sub("", path.read_text(encoding="utf-8"))
    seen: dict = {}
    out = set()
    for m in re.finditer(r"^#{1,6}\s+(.*?)\s*#*\s*$", text, re.M):
        s = _slug(m.group(1))
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


_LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


@pytest.mark.parametrize("doc", LINKED_DOCS, ids=_rel)
def test_relative_links_resolve(doc):
    text = _FENCE.sub("", doc.read_text(encoding="utf-8"))
    bad = []
    for target in _LINK.findall(text):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):          # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (doc.parent / path).resolve() if path else doc
        if not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(f"{target}: no heading #{anchor} in {_rel(dest)}")
    assert not bad, f"{_rel(doc)}: " + "; ".join(bad)


FORBIDDEN = [
    (re.compile(r"\.\./shared\b"), "a path beside the checkout (the data the project uses is in params/)"),
    (re.compile(r"/work/"), "a path of one machine"),
    (re.compile(r"\bsessions?\b", re.I), "development history (sessions)"),
    (re.compile(r"\bissues?\s*(?:#\s*\d*|\d+)", re.I), "an issue number"),
    (re.compile(r"turn-coordinated-wip"), "a branch that does not exist"),
]


@pytest.mark.parametrize("doc", LINKED_DOCS, ids=_rel)
def test_user_docs_hold_no_development_history(doc):
    text = doc.read_text(encoding="utf-8")
    hits = [f"line {text.count(chr(10), 0, m.start()) + 1}: {m.group(0)!r} ({why})"
            for rx, why in FORBIDDEN for m in rx.finditer(text)]
    assert not hits, f"{_rel(doc)}: " + "; ".join(hits)


def test_the_test_kit_page_holds_the_example_file_as_it_is():
    """docs/testing-your-ground-station.md shows examples/test_my_gcs.py whole; the copy is the file."""
    page = (ROOT / "docs" / "testing-your-ground-station.md").read_text(encoding="utf-8")
    blocks = re.findall(r"^```python\n(.*?)^```", _section(page, "A complete example"), re.S | re.M)
    assert blocks, "no python block in 'A complete example'"
    assert blocks[-1] == (ROOT / "examples" / "test_my_gcs.py").read_text(encoding="utf-8"), \
        "the example on docs/testing-your-ground-station.md differs from examples/test_my_gcs.py"
