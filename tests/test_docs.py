"""The docs as a reader meets them: README starts with the two commands, every relative link in README.md and
docs/ points at a file (and a heading) that exists, and what other parts of absim write into README or read from
it is there (the scoreboard's markers, the example firmware, each benchmark's figures file)."""

import re
import shlex
from pathlib import Path

import pytest

from tools.scoreboard.command import MARKERS

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").rglob("*.md"))]
COMMANDS = [
    'python3 -m venv .venv && .venv/bin/pip install -e ".[test]" && .venv/bin/absim run',
    ".venv/bin/python -m pytest -q",
]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)
CODE = re.compile(r"`[^`\n]*`")


def prose(text: str) -> str:
    """The Markdown without its code blocks and code spans, where brackets are not links."""
    return CODE.sub("", FENCE.sub("", text))


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, code marks and punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    return {slug(m) for m in re.findall(r"^#+ (.*)$", FENCE.sub("", page.read_text()), re.M)}


def test_readme_starts_with_the_two_commands():
    text = README.read_text()
    first_block = re.search(r"^```sh\n(.*?)^```", text, re.S | re.M)
    assert first_block is not None
    before = text[: first_block.start()].strip()
    assert before == "# absim"  # nothing but the title before the commands
    assert first_block.group(1).strip().splitlines() == COMMANDS


def test_ci_runs_readmes_test_command():
    """.ci/run runs README's second command (inside its own venv): the one CI result README promises."""
    ci = (ROOT / ".ci" / "run").read_text()
    assert shlex.split(COMMANDS[1])[1:] == ["-m", "pytest", "-q"]
    assert re.search(r"^PATH=\S+ python -m pytest -q$", ci, re.M)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page):
    broken = []
    for target in LINK.findall(prose(page.read_text())):
        if re.match(r"[a-z]+:", target):  # https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target}: no heading #{anchor} in {dest.relative_to(ROOT)}")
    assert not broken, f"{page.relative_to(ROOT)}: " + "; ".join(broken)


def test_readme_keeps_what_other_parts_need():
    text = README.read_text()
    start, end = MARKERS  # absim bench control --docs rewrites the table between them
    assert text.count(start) == 1 and text.count(end) == 1 and text.index(start) < text.index(end)
    example = (ROOT / "docs" / "examples" / "bang_bang.py").read_text().strip()
    assert example in text and len(example.splitlines()) < 40
    assert "--firmware docs/examples/bang_bang.py:BangBang" in text
    assert "[docs/decisions.md](docs/decisions.md)" in text


def test_every_benchmark_that_writes_figures_is_listed():
    """Each benchmark that writes a figures file names it in docs/figures.md, and the file it wrote is there."""
    index = (ROOT / "docs" / "figures.md").read_text()
    for bench in sorted((ROOT / "benchmarks").glob("*.py")):
        source = bench.read_text()
        written = re.findall(r'add_write_argument\(\w+, "([^"]+)"\)', source)
        for name in written:
            assert f"[figures/{name}](figures/{name})" in index, f"{bench.name}: {name} not in docs/figures.md"
            head = (ROOT / "docs" / "figures" / name).read_text().splitlines()
            assert f"Written by `benchmarks/{bench.name}`" in head[2], name
            assert any(line.startswith("Command: `.venv/bin/python benchmarks/") for line in head[:10]), name
