"""``absim keygen FILE``: a new SecOC key file (mode 0600) for nodes started by hand.

``absim run`` makes new keys for every run in its run folder and needs none of this; a key file is for
``absim sim`` and ``absim ecu`` started separately (both with ``--key-file FILE``), or for ``absim run
--key-file FILE``. Reusing one key file across sessions lets frames recorded in one session be replayed into
another (``dbc.secoc``): make a new one per session where that matters.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_subparser(sub: argparse._SubParsersAction) -> None:
    ap = sub.add_parser(
        "keygen",
        help="write a new SecOC key file (mode 0600) for nodes started by hand",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("file", type=Path, metavar="FILE", help="the key file to create (never overwritten)")
    ap.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from dbc import secoc
    from dbc.messages import SECURED

    path = secoc.write_keys(args.file, secoc.Keys.generate(SECURED))
    print(f"{path}: SecOC keys for {', '.join(SECURED)} (mode 0600)")
    return 0
