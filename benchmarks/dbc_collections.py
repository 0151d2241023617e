"""Survey: how a DBC collection's files load for ``absim replay --dbc``, each as cantools takes it and as absim does.

    .venv/bin/python benchmarks/dbc_collections.py DIR [--write docs/figures/dbc-collections.md] [--label TEXT]

DIR is a folder of .dbc files, e.g. the ``opendbc/dbc`` folder of a checkout of commaai/opendbc (its top-level
files; the generator's parts are not whole DBCs). For each file: does cantools load it strictly, with
``strict=False``, or not at all; does absim's ``tools.replay.user_dbc`` load it strictly, leniently (and what it
ignored, by kind) or not; and the time absim's load takes (the strict try included). Where cantools' lenient
load succeeds too, every message is compared with absim's (id, length, each signal's layout, scaling and
value table): they must be the same.

``--write FILE`` also writes the table as Markdown (docs/figures/dbc-collections.md is this survey's), with
the date, the folder's git commit where it has one, and the command.
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import cantools

from dbc.base.errors import DbcError
from tools.replay.user_dbc import load_user_dbc


def _cantools(path: Path) -> tuple[str, cantools.database.can.Database | None]:
    for strict in (True, False):
        try:
            return ("strict" if strict else "strict=False"), cantools.database.load_file(path, strict=strict)
        except Exception:  # noqa: BLE001 - any refusal is a refusal
            continue
    return "refused", None


def _layout(db) -> dict[str, tuple]:
    return {
        m.name: (
            m.frame_id,
            m.is_extended_frame,
            m.length,
            tuple(
                (s.name, s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset, s.is_float, str(s.choices))
                for s in m.signals
            ),
        )
        for m in db.messages
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path, metavar="DIR", help="a folder of .dbc files")
    ap.add_argument("--write", type=Path, default=None, metavar="FILE", help="also write the table as Markdown")
    ap.add_argument("--label", default=None, help="what the folder is, for the Markdown (default: its path)")
    args = ap.parse_args()
    files = sorted(args.folder.glob("*.dbc"))
    if not files:
        print(f"dbc_collections: error: no .dbc file in {args.folder}", file=sys.stderr)
        return 1
    rows, tally, kinds = [], Counter(), Counter()
    for path in files:
        by_cantools, ref = _cantools(path)
        start = time.perf_counter()
        try:
            dbc = load_user_dbc(path, {})
            mode = "lenient" if dbc.lenient else "strict"
            ignored = Counter(i.kind for i in dbc.ignored)
            same = "yes" if ref is None or _layout(ref) == _layout(dbc.db) else "**no**"
        except DbcError as e:
            mode, ignored, same = "refused: " + str(e).split(": ", 1)[1][:80], Counter(), ""
        took = time.perf_counter() - start
        tally[(by_cantools, mode.split(":")[0])] += 1
        kinds.update(ignored)
        what = ", ".join(f"{k} {n}" for k, n in sorted(ignored.items()))
        rows.append(
            f"| {path.name} | {by_cantools} | {mode} | {what} | {same if ref is not None else ''} | {took:.2f} |"
        )
    head = [
        "| file | cantools | absim | ignored (kind, count) | same as cantools' strict=False | absim's load [s] |",
        "|---|---|---|---|---|---|",
    ]
    total = Counter()
    for (_, mode), n in tally.items():
        total[mode] += n
    summary = (
        f"{len(files)} files: cantools loads {sum(n for (c, _), n in tally.items() if c == 'strict')} strictly, "
        f"{sum(n for (c, _), n in tally.items() if c == 'strict=False')} more with strict=False; absim loads "
        f"{total['strict']} strictly and {total['lenient']} leniently, refuses {total['refused']}. Ignored, by "
        f"kind: " + (", ".join(f"{k} {n}" for k, n in sorted(kinds.items())) or "nothing")
    )
    print("\n".join([*head, *rows, "", summary]))
    if args.write:
        commit = subprocess.run(
            ["git", "-C", str(args.folder), "log", "-1", "--format=%H %cs"], capture_output=True, text=True
        )
        source = args.label or str(args.folder)
        if commit.returncode == 0:
            source += f" at commit {commit.stdout.strip()}"
        stamp = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
        lines = [
            "# The DBCs of a collection, loaded for `absim replay --dbc`",
            "",
            f"Measured {stamp} on {source}, with cantools {cantools.__version__}:",
            "",
            "    .venv/bin/python benchmarks/dbc_collections.py DIR --write docs/figures/dbc-collections.md "
            "--label ...",
            "",
            summary,
            "",
            *head,
            *rows,
            "",
        ]
        args.write.parent.mkdir(parents=True, exist_ok=True)
        args.write.write_text("\n".join(lines))
        print(f"wrote {args.write}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
