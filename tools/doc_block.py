"""A block of a Markdown file that a command or a benchmark writes: what stands between two HTML comments
(``<!-- name: written by ... -->`` and ``<!-- /name -->``), rewritten whole on each run, the rest of the file as
it is (README's scoreboard and campaign, docs/faults.md's matrix, docs/campaigns.md's report)."""

from __future__ import annotations

from pathlib import Path


def write_block(path: Path, markers: tuple[str, str], body: str) -> bool:
    """``body`` between the ``markers`` (start, end) of the file at ``path``, in place of what stood there;
    False, and the file left alone, where it lacks either marker."""
    start, end = markers
    text = path.read_text()
    if start not in text or end not in text:
        return False
    head, rest = text.split(start, 1)
    path.write_text(head + start + "\n" + body.rstrip("\n") + "\n" + rest[rest.index(end) :])
    return True
