"""``absim slip-table``: generate the firmware's optimal-slip table from the tyre model (figure 3)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from dbc.node.runtime import write_text_atomic
from ecu.slip_table import SlipTable
from vehicle_sim.params import TyreParams
from vehicle_sim.tyre import pseudo_static_mu

#: The grid of figure 3: v 5..45 m/s, theta 1..4.
V_GRID = np.linspace(5.0, 45.0, 41)
THETA_GRID = np.linspace(1.0, 4.0, 31)
_S_SCAN = np.linspace(1e-3, 1.0 - 1e-3, 2000)


def first_peak_slip(v: float, theta: float, p: TyreParams = TyreParams()) -> float:
    """The slip of the first interior maximum of the pseudo-static curve at (v, theta) [-].

    At high speed and large theta the curve rises again towards s = 1 (the sigma2 vr term), so the
    global maximum can be the locked wheel; the first interior maximum is the one an ABS wants.
    """
    mu = pseudo_static_mu(_S_SCAN, v, theta, p)
    rising = np.diff(mu) > 0
    peaks = np.nonzero(rising[:-1] & ~rising[1:])[0] + 1
    if peaks.size == 0:
        raise ValueError(f"the pseudo-static curve has no interior maximum at v = {v} m/s, theta = {theta}")
    i = int(peaks[0])
    from scipy.optimize import minimize_scalar  # here, not at the top: importing this module needs no scipy

    res = minimize_scalar(
        lambda s: -float(pseudo_static_mu(s, v, theta, p)),
        bounds=(_S_SCAN[i - 1], _S_SCAN[i + 1]),
        method="bounded",
        options={"xatol": 1e-10},
    )
    return float(res.x)


def build_table(
    p: TyreParams = TyreParams(), v_grid: np.ndarray = V_GRID, theta_grid: np.ndarray = THETA_GRID
) -> SlipTable:
    values = np.array([[first_peak_slip(v, th, p) for th in theta_grid] for v in v_grid])
    return SlipTable(v_grid, theta_grid, values)


def add_subparser(sub: argparse._SubParsersAction) -> None:
    ap = sub.add_parser(
        "slip-table",
        help="generate the ECU's optimal-slip table from the tyre model",
        description="Compute s_hat(v, theta), the first interior maximum of the pseudo-static mu-slip "
        "curve, on the grid of figure 3 (v 5..45 m/s, theta 1..4) and write it as firmware calibration.",
    )
    ap.add_argument("--out", type=Path, default=None, help="output file (default: print to stdout)")
    ap.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    text = build_table().to_json(source="absim slip-table (vehicle_sim.tyre.pseudo_static_mu, table A1)") + "\n"
    if args.out is None:
        print(text, end="")
    else:
        write_text_atomic(args.out, text)
        print(f"wrote {args.out}")
    return 0
