"""The generated figures files of docs/figures/: one per benchmark, rewritten by it on each run.

Each file starts with the same head: what wrote it, when (UTC), on what machine (``platform``, CPU count, the
load average at the start and at the end of the run: the machine is shared, and a busy one moves every figure)
and with which command. The figures below it are the benchmark's own printout, never copied by hand.

A benchmark either builds its own Markdown body and calls :func:`write`, or prints through a :class:`Printout`,
which keeps what it printed and writes it as the body.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import shlex
import sys
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / "docs" / "figures"


def load() -> str:
    """The load average over 1, 5 and 15 minutes, as "1.0 / 0.8 / 0.5"."""
    one, five, fifteen = os.getloadavg()
    return f"{one:.1f} / {five:.1f} / {fifteen:.1f}"


def add_write_argument(ap: argparse.ArgumentParser, name: str) -> None:
    """``--write FILE`` (default ``docs/figures/NAME``) and ``--no-write`` on a benchmark's parser."""
    ap.add_argument(
        "--write",
        type=Path,
        default=FIGURES / name,
        metavar="FILE",
        help=f"where the figures go, as Markdown (default: docs/figures/{name}, which this benchmark owns)",
    )
    ap.add_argument("--no-write", dest="write", action="store_const", const=None, help="print the figures only")


def machine(packages: tuple[str, ...] = ()) -> str:
    """One line: platform, Python, CPU count and the versions of ``packages`` (distribution names)."""
    versions = "".join(f", {p} {metadata.version(p)}" for p in packages)
    return f"{platform.platform()}, python {platform.python_version()}{versions}, {os.cpu_count()} CPUs"


def header(title: str, script: str, packages: tuple[str, ...] = (), load_at_start: str | None = None) -> list[str]:
    """The head of a figures file, as Markdown lines: title, date, machine, load, command."""
    name = Path(script).name
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    loads = f"at the start {load_at_start}, at the end {load()}" if load_at_start else load()
    return [
        f"# {title}",
        "",
        f"Written by `benchmarks/{name}` on each run; do not edit by hand.",
        "",
        f"Measured {stamp} on {platform.node() or 'this machine'}: {machine(packages)}; load average "
        f"(1 / 5 / 15 min) {loads}.",
        "",
        f"Command: `{shlex.join(['.venv/bin/python', f'benchmarks/{name}', *sys.argv[1:]])}`",
        "",
    ]


def write(path: Path | None, head: list[str], body: list[str]) -> None:
    """Write ``head`` and ``body`` to ``path`` whole (a partial name, then renamed); nothing if ``path`` is None."""
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial")
    tmp.write_text("\n".join([*head, *body, ""]))
    tmp.replace(path)
    print(f"wrote {path}", file=sys.stderr)


class Printout:
    """Prints a benchmark's lines as it goes and writes them, under the head, as a figures file."""

    def __init__(self, title: str, script: str, packages: tuple[str, ...] = ()) -> None:
        self.title, self.script, self.packages = title, script, packages
        self.load_at_start = load()
        self.lines: list[str] = []

    def __call__(self, text: str = "") -> None:
        print(text, flush=True)
        self.lines.extend(text.splitlines() or [""])

    def write(self, path: Path | None, doc: str | None = None) -> None:
        """The printout in a text block, then ``doc`` (the benchmark's docstring: what it measures, and how)."""
        body = ["## Figures", "", "```text", *self.lines, "```"]
        body += ["", "## What is measured", "", doc.strip()] if doc else []
        write(path, header(self.title, self.script, self.packages, self.load_at_start), body)
