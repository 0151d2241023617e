"""The default Rerun layout of a run: it reads like the paper's figures 4-8, plus events and bus health.

A replay (``absim replay``) records the same ``/ecu`` entities, with the ECU's logged status under ``/log``
and the shadow controller's command under ``/shadow`` where a live run has the plant under ``/sim``; one
layout shows both, a view simply staying empty of what a recording does not have."""

from __future__ import annotations

import rerun.blueprint as rrb


def _series(name: str, *paths: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=name, origin="/", contents=list(paths))


def default_blueprint() -> rrb.Blueprint:
    states = rrb.Grid(
        _series("z (m)", "/sim/z"),
        _series("v (m/s)", "/sim/v"),
        _series("omega (rad/s)", "/sim/omega"),
        _series("vr (m/s)", "/sim/vr"),
        _series("theta", "/sim/theta"),
        _series("sigma (m/s)", "/ecu/sigma", "/log/sigma"),
        name="Plant states (figure 4)",
    )
    brake = rrb.Vertical(
        _series("brake pressure (Pa)", "/sim/pb_applied", "/ecu/pb_cmd", "/sim/driver_pb", "/shadow/pb_cmd"),
        _series("slip", "/sim/slip", "/ecu/s_hat", "/ecu/slip_hat", "/log/s_hat", "/log/slip_hat"),
        name="Brake pressure (figure 5)",
    )
    estimates = rrb.Grid(
        _series("z and z_hat", "/sim/z", "/ecu/z_hat"),
        _series("v and v_hat", "/sim/v", "/ecu/v_hat", "/log/v_hat"),
        _series("vr and vr_hat", "/sim/vr", "/ecu/vr_hat"),
        _series("theta and theta_hat", "/sim/theta", "/ecu/theta_hat", "/ecu/theta_raw", "/log/theta_hat"),
        _series("omega measured", "/sim/omega", "/ecu/omega_meas"),
        _series("sigma_hat", "/ecu/sigma", "/log/sigma"),
        name="Estimates over truth (figure 6)",
    )
    errors = rrb.Grid(
        _series("error in z", "/analysis/error/z"),
        _series("error in v (m/s)", "/analysis/error/v"),
        _series("error in vr (m/s)", "/analysis/error/vr"),
        _series("normalised error in theta", "/analysis/error/theta_rel"),
        name="Estimation errors (figure 7)",
    )
    observer = rrb.Vertical(
        _series("e_y (rad/s)", "/ecu/e_y"),
        _series("injection nu and nu_eq", "/ecu/nu", "/ecu/nu_eq"),
        name="Observer e_y (figure 8)",
    )
    health = rrb.Vertical(
        _series("rejected frames", "/sim/bus/rejected/**", "/ecu/bus/rejected/**"),
        _series("frames sent and accepted", "/sim/bus/tx/**", "/sim/bus/rx/**", "/ecu/bus/tx/**", "/ecu/bus/rx/**"),
        _series("ECU mode, faults and tick lateness (ms)", "/ecu/mode", "/ecu/faults", "/ecu/late_ms", "/sim/pb_source",
                "/shadow/mode"),
        name="Bus health",
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Tabs(states, brake, estimates, errors, observer, health),
            rrb.TextLogView(name="Events", origin="/", contents=["/sim/events", "/ecu/events", "/run/events", "/replay/events"]),
            column_shares=[4, 1],
        ),
        collapse_panels=True,
    )
