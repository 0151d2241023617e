"""``absim paper``: reproduce the paper's results in one process, no bus (figures 1-8 and Proposition 1)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from dbc.node.runtime import write_json
from ecu.calibration import Calibration, ModelCalibration
from ecu.firmwares.observer_smc import PAPER_INITIAL_ESTIMATE
from ecu.model import observer_gain
from ecu.slip_table import SlipTable
from tools.loop import metrics
from tools.loop.closed_loop import LoopConfig, LoopResult, paper_controller, run_loop
from tools.paper.make_slip_table import first_peak_slip
from vehicle_sim.road import ThetaProfile
from vehicle_sim.scenario import DEFAULT_THETA


def loop_metrics(res: LoopResult, with_observer: bool) -> dict:
    t, v, d = res.t, res.x[:, 1], res.x[:, 3]
    ts = metrics.time_to_sliding(t, res.sigma)
    out = {
        "time_to_sliding_s": ts,
        "v_at_5s": metrics.value_at(t, v, 5.0),
        "stop_distance_m": metrics.distance_at_speed(t, v, d, 2.0),
        "pb_min": float(res.pb.min()),
        "pb_max": float(res.pb.max()),
        # slip error against the target the controller was holding, once sliding
        "slip_rms_after_sliding": metrics.rms_after(t, res.slip - res.s_hat, ts),
    }
    if with_observer:
        th_err = (res.theta - res.theta_hat) / res.theta
        out["theta_hat_rel_error_at_5s"] = metrics.value_at(t, th_err, 5.0)
        out["v_error_at_5s"] = metrics.value_at(t, v - res.x_hat[:, 1], 5.0)
        late = t >= 1.0
        out["ey_max_after_1s"] = float(np.abs(res.e_y[late]).max()) if late.any() else None
    return out


def reproduce(out: Path, theta: ThetaProfile) -> dict:
    """Run everything and write the figures and paper.json into out."""
    # matplotlib (figures) and scipy.integrate (slip_study) here, not at the top: `absim paper --help` and a
    # bad --theta answer at once
    from tools.paper import figures, proposition1, slip_study

    out.mkdir(parents=True, exist_ok=True)
    # an earlier run's results go first: a run that fails or is killed never leaves them beside its figures
    (out / "paper.json").unlink(missing_ok=True)
    mc = ModelCalibration()
    table = SlipTable.load()
    runs = {}
    for mode in ("full_state", "observer"):
        cfg = LoopConfig(
            mode=mode,
            theta=theta,
            observer_x0=PAPER_INITIAL_ESTIMATE,
            calibration=Calibration(controller=paper_controller(mode)),
            v_stop=0.0,
        )
        runs[mode] = run_loop(cfg)
    r = mc.r
    figures.mu_slip(out)
    figures.optimal_slip(table, out)
    figures.plant_states(
        runs["full_state"], r, out, "fig4_plant_states.png", "Figure 4: plant states, theta and sigma", False
    )
    figures.brake_pressure(runs["full_state"], out)
    figures.plant_states(
        runs["observer"], r, out, "fig6_observer_states.png", "Figure 6: plant (dotted) and estimated states", True
    )
    figures.estimation_errors(runs["observer"], out)
    figures.output_error(runs["observer"], out)
    result = {
        "theta_profile": str(theta),
        "gains": [float(x) for x in observer_gain(mc, -1.0)],
        "lmi": proposition1.analyse(mc),
        "slip_table": {f"{th:g}": first_peak_slip(13.41, th) for th in (1.0, 2.5, 4.0)},
        "full_state": loop_metrics(runs["full_state"], False),
        "observer": loop_metrics(runs["observer"], True),
        "optimal_slip_study": slip_study.study(table),
    }
    write_json(out / "paper.json", result)
    return result


def add_subparser(sub: argparse._SubParsersAction) -> None:
    ap = sub.add_parser(
        "paper",
        help="reproduce the paper's figures 1-8, gains and Proposition 1 (one process, no bus)",
        description="Run the full-state loop (figures 4-5) and the observer loop (figures 6-8) for 5 s at the "
        "1 ms ECU tick, check Proposition 1, compare the table's slip with the best constant slip, and write "
        "PNG figures and paper.json.",
    )
    ap.add_argument("--out", type=Path, default=Path("runs/paper"), help="output folder (default: runs/paper)")
    ap.add_argument(
        "--theta",
        default=DEFAULT_THETA,
        metavar="KNOTS",
        help=f'road condition as time:theta knots, linear in between (default: "{DEFAULT_THETA}")',
    )
    ap.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    res = reproduce(args.out, ThetaProfile.parse(args.theta))
    fs, ob, lmi = res["full_state"], res["observer"], res["lmi"]
    print(f"gains g1 g2 g3 = {res['gains'][0]:.4f} {res['gains'][1]:.4f} {res['gains'][2]:.4f}")
    print(
        f"Proposition 1: printed certificate holds: {lmi['paper_holds']} "
        f"(worst eigenvalue {lmi['paper_worst_eig']:.3g} at "
        f"s_hat {lmi['paper_worst_at']['s_hat']:.3g}, ds_hat/dt {lmi['paper_worst_at']['ds_hat_dt']:.3g}); "
        f"synthesized holds: {lmi['synth_holds']}"
    )
    for name, m in (("full state", fs), ("observer", ob)):
        print(
            f"{name}: sliding after {m['time_to_sliding_s']} s, v(5 s) = {m['v_at_5s']:.2f} m/s, "
            f"distance to 2 m/s = {m['stop_distance_m']} m, Pb in [{m['pb_min']:.0f}, {m['pb_max']:.0f}] Pa"
        )
    print(f"wrote {args.out}/paper.json and 8 figures in {time.perf_counter() - t0:.0f} s")
    return 0
