"""``absim bench control``: every firmware on every scenario of the library, against the physical limit and
the oracle (``tools.scoreboard.board``), and on the two-track car's scenarios against the four-wheel limit
(``tools.scoreboard.car_board``). It writes scoreboard.json (the car's rows as ``car_rows``), scoreboard.csv (the
quarter car's rows), scoreboard_car.csv (the car's), scoreboard.md (both tables) and scoreboard.png into --out;
``--docs`` also writes the tables into docs/scoreboard.md and README.md and the chart into docs/figures/.
``--bus SCENARIO:FIRMWARE`` runs that row through ``absim run`` (the default bus, lockstep) and checks that it
stops where the closed loop does.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from dbc.base.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
BUS_TOLERANCE = 1e-3  #: the bus run's distance may differ from the closed loop's by this fraction


def add_subparser(sub: argparse._SubParsersAction) -> None:
    ap = sub.add_parser(
        "bench",
        help="the firmwares' benches: `absim bench control`, `absim bench regulation`",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    what = ap.add_subparsers(dest="bench", required=True, metavar="BENCH")
    c = what.add_parser(
        "control",
        help="every firmware on every scenario: the scoreboard",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    c.add_argument("--out", type=Path, default=Path("runs/bench"), help="output folder (default: runs/bench)")
    c.add_argument(
        "--scenarios",
        default=None,
        metavar="NAMES",
        help="comma-separated library names, the quarter car's and the car's (default: the whole library, "
        "tools/scenarios/)",
    )
    c.add_argument(
        "--firmwares",
        default=None,
        metavar="NAMES",
        help="comma-separated firmwares: built-in names or package.module:Name (default: the built-ins)",
    )
    c.add_argument(
        "--bus",
        default=None,
        metavar="SCENARIO:FIRMWARE",
        help="run this row through `absim run` as well and check that it matches the closed loop",
    )
    c.add_argument(
        "--docs",
        action="store_true",
        help="also write the table into docs/scoreboard.md and README.md, the chart into docs/figures/",
    )
    c.set_defaults(handler=_control)
    from tools.regulation.command import add_to

    add_to(what)
    ap.set_defaults(handler=_control)  # never reached without BENCH (required); the table's test asks for one


def _control(args: argparse.Namespace) -> int:
    from ecu.interface import firmware_class
    from tools.scoreboard import board as sb
    from tools.scoreboard import car_board as cb

    if args.bus is not None:
        return _bus_check(args.bus, args.out)
    library = sb.LIBRARY + cb.CAR_LIBRARY
    names = tuple(args.scenarios.split(",")) if args.scenarios else library
    unknown = [n for n in names if n not in library]
    if unknown:
        raise ConfigError(f"--scenarios: unknown {', '.join(unknown)} (the library: {', '.join(library)})")
    firmwares = tuple(args.firmwares.split(",")) if args.firmwares else sb.FIRMWARES
    for fw in firmwares:  # a firmware that cannot be loaded is refused at once, not after a scenario's limit
        firmware_class(fw)
    t0 = time.perf_counter()

    def progress(i: int, n: int, c) -> None:
        print(
            f"absim bench control: {i}/{n} {c.scenario} ({c.variant}) {time.perf_counter() - t0:.0f} s",
            file=sys.stderr,
            flush=True,
        )

    board = sb.scoreboard(sb.cases([n for n in names if n in sb.LIBRARY]), firmwares, progress=progress)
    car_names = [n for n in names if n in cb.CAR_LIBRARY]
    board["car_rows"] = []
    for i, name in enumerate(car_names):
        board["car_rows"] += cb.score_car_case(cb.car_case(name), firmwares)
        print(
            f"absim bench control: {i + 1}/{len(car_names)} {name} (two-track) {time.perf_counter() - t0:.0f} s",
            file=sys.stderr,
            flush=True,
        )
    board["wall_s"] = time.perf_counter() - t0  # compiling included
    car_md = cb.to_car_markdown(board["car_rows"], firmwares) if car_names else ""
    more = {"scoreboard_car.csv": cb.to_car_csv(board["car_rows"])} if car_names else {}
    paths = sb.write(board, args.out, car_md, more)
    if args.docs:
        paths += _docs(board, car_md)
    s = sb.summary(board["rows"])
    print(
        f"absim bench control: {len(board['rows'])} rows and {len(board['car_rows'])} of the car in "
        f"{board['wall_s']:.0f} s; {s['ours']}: at most "
        f"{sb._fmt(s['ours_ratio_to_limit_max'])} of the limit (median {sb._fmt(s['ours_ratio_to_limit_median'])}) "
        "on the quarter car; wrote " + ", ".join(str(p) for p in paths)
    )
    return 0


MARKERS = ("<!-- scoreboard: written by absim bench control --docs -->", "<!-- /scoreboard -->")


def _docs(board: dict, car_md: str) -> list[Path]:
    """The tables (the quarter car's, then the car's ``car_md``) between the scoreboard markers of
    docs/scoreboard.md and README.md, and the chart docs/figures/scoreboard.png."""
    from tools.scoreboard import board as sb

    fig = ROOT / "docs" / "figures"
    fig.mkdir(parents=True, exist_ok=True)
    sb.to_png(board, fig / "scoreboard.png")
    table = sb.to_markdown(board) + (f"\n{car_md}" if car_md else "")
    written = [fig / "scoreboard.png"]
    from tools.doc_block import write_block

    written += [p for p in (ROOT / "docs" / "scoreboard.md", ROOT / "README.md") if write_block(p, MARKERS, table)]
    return written


def _bus_check(row: str, out: Path) -> int:
    """Row SCENARIO:FIRMWARE through ``absim run`` (lockstep, the default bus) against the closed loop."""
    from tools.scoreboard import board as sb

    scenario, sep, firmware = row.partition(":")
    if not sep or scenario not in sb.LIBRARY:
        raise ConfigError(
            f"--bus: expected SCENARIO:FIRMWARE with SCENARIO one of {', '.join(sb.LIBRARY)}, got {row!r}"
        )
    c = sb.case(scenario, "average")
    loop = sb.row_figures(sb.run_row(c, firmware), c.cfg.calibration.controller.tick, c.cfg.v_stop)
    run_out = out / f"bus-{scenario}-{firmware.replace(':', '-').replace('/', '-')}"
    res = subprocess.run(
        [sys.executable, "-m", "tools.cli.main", "run", str(c.path), "--firmware", firmware, "--out", str(run_out)],
        capture_output=True,
        text=True,
    )
    if res.returncode != 0:
        raise ConfigError(f"--bus: absim run failed: {res.stderr.strip().splitlines()[-1] if res.stderr else ''}")
    bus = json.loads((run_out / "summary.json").read_text())["stop_distance_m"]
    ref = loop["stop_distance_m"]
    ok = ref is not None and abs(bus - ref) <= BUS_TOLERANCE * ref
    print(
        f"absim bench control: {scenario}:{firmware} stops after {bus:.3f} m on the bus, {ref:.3f} m in the closed "
        f"loop ({'match' if ok else 'MISMATCH'}, tolerance {BUS_TOLERANCE:.1%})"
    )
    return 0 if ok else 1
