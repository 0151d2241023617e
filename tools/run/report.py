"""A run folder's summary.json and run.png, from the nodes' traces and reports and the CAN log."""

from __future__ import annotations

import json
from pathlib import Path

import can
import numpy as np

from dbc.node.runtime import atomic_output, read_trace, write_json
from ecu.diag.nvm import NAME as NVM
from ecu.diag.nvm import stored_in
from tools.loop import metrics


def read_json(path: Path) -> dict:
    """A node's or a run's JSON report, or {} where it is missing or unreadable (what a crash left)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def count_log(path: Path, logger: dict | None = None) -> int:
    """Frames in a CAN log: as its logger reported them (``logger``, logger.json: written once the log was
    closed whole) where that report is the log's, else those python-can reads back from it (a logger killed:
    reading a long log back costs most of a second at every run's end)."""
    if logger and "frames" in logger and Path(logger.get("log", "")).resolve() == path.resolve():
        return int(logger["frames"])
    if not path.exists():
        return 0
    with can.LogReader(str(path)) as reader:
        return sum(1 for _ in reader)


def _stalls(lateness: dict) -> dict:
    """A node's host stalls (ticks later than 20 ms, with their catch-up): how many, the ticks, the longest."""
    return {
        "count": lateness.get("stalls", 0),
        "ticks": lateness.get("stall_ticks", 0),
        "longest_ms": lateness.get("stall_max_ms", 0.0),
    }


def _authentication(sim: dict, ecu: dict) -> dict:
    """SecOC on the bus: whether the nodes authenticated, each node's rejections by kind, and when the
    simulator's AUTH_FAILURES was first raised (an attack: forged or replayed frames, or a wrong key)."""
    rejected = {
        name: {k: node.get("rx", {}).get(k, 0) for k in ("auth", "freshness")}
        for name, node in (("sim", sim), ("ecu", ecu))
        if node
    }
    alarms = sim.get("auth_alarms_s") or []
    return {
        "on": bool(sim.get("authenticated")),
        "rejected": rejected,
        "attack_detected": bool(alarms) or any(v for r in rejected.values() for v in r.values()),
        "auth_failures_at_s": alarms[0] if alarms else None,
    }


def _car(car: dict, st: dict, et: dict) -> dict:
    """The four-wheel car's figures (``vehicle_sim.car_record.CarStats``) and the largest error of the ECU's speed
    reference against the car's true speed [m/s], each ECU tick against the simulator's tick it answered (None
    where the ECU records no reference)."""
    error = None
    if "v_ref" in et and "sim_tick" in et and "v" in st and st["v"].size:
        ticks = et["sim_tick"].astype(np.int64)
        ok = (ticks >= 0) & (ticks < st["v"].size) & np.isfinite(et["v_ref"])
        if ok.any():
            error = float(np.max(np.abs(et["v_ref"][ok] - st["v"][ticks[ok]])))
    return {**car, "speed_reference_max_error_m_s": error}


def _rows(trace: dict) -> int | None:
    """A trace's rows, or None without one."""
    return len(trace["t"]) if "t" in trace else None


def summarize(
    out: Path,
    log: Path,
    mode: str,
    bus: str,
    extra: dict | None = None,
    with_plot: bool = True,
    nvm: Path | None = None,
) -> dict:
    """Write out/summary.json (and, ``with_plot``, run.png: ``plot_run``) from what the nodes left in ``out``
    and the ECU's NVM file ``nvm`` (None: in ``out``); works on what a crash left too."""
    sim, ecu = read_json(out / "sim.json"), read_json(out / "ecu.json")
    st = read_trace(out / "sim_trace.csv") if (out / "sim_trace.csv").exists() else {}
    et = read_trace(out / "ecu_trace.csv") if (out / "ecu_trace.csv").exists() else {}
    rejected = 0
    for node in (sim, ecu):
        rx = node.get("rx", {})
        rejected += sum(rx.get(k, 0) for k in ("crc", "counter", "length", "unknown_id", "auth", "freshness"))
    lateness = ecu.get("lateness")
    startup, fallback, took_at = brake_sources(st.get("t", np.zeros(0)), st.get("source", np.zeros(0)))
    # the ECU's figures while it held the brake: before and after, the driver has it
    active = et["mode"] == 1 if et.get("mode", np.array([])).size else np.zeros(0, bool)
    summary = {
        "stop_distance_m": sim.get("distance_m"),
        "stop_time_s": sim.get("t_end_s"),
        "v_final": sim.get("v_final"),
        # a firmware without a sliding surface or a road estimate has neither figure
        "time_to_sliding_s": metrics.time_to_sliding(et["t"][active], et["sigma"][active])
        if active.any() and "sigma" in et
        else None,
        "theta_hat_final": float(et["theta_hat"][active][-1]) if active.any() and "theta_hat" in et else None,
        "theta_final": float(st["theta"][-1]) if st.get("theta", np.array([])).size else None,  # the quarter car's
        # a node that never wrote its report (killed, or hung and then killed): the ticks its trace holds
        "ticks": sim.get("ticks", _rows(st)),
        "ecu_ticks": ecu.get("ticks", _rows(et)),
        "frames_logged": count_log(log, read_json(out / "logger.json")),
        "frames_rejected": rejected,
        "deadline_misses": lateness["deadline_misses"] if lateness else 0,
        "mode": mode,
        "bus": bus,
        "driver_fallback": bool(fallback),
        "driver_fallback_ticks": fallback,
        "startup_driver_ticks": startup,
        "ecu_took_brake_at_s": took_at,
        "answers_missed": sim.get("answers_missed"),
        # the ticks whose command the ECU's supervisor clamped to [0, the driver's demand] (ecu.supervisor.hold_in)
        "commands_clamped": ecu.get("commands_clamped"),
        "authentication": _authentication(sim, ecu),
        "log": log.name,
        **({"car": _car(sim["car"], st, et)} if "car" in sim else {}),  # the four-wheel car's figures
        **(extra or {}),
    }
    # real time: the ordinary ticks' lateness and deadline misses, the host stalls apart (dbc.node.clock.Lateness)
    if lateness:
        summary["tick_lateness_ms"] = {k: lateness[k] for k in ("p50_ms", "p99_ms", "max_ms")}
        summary["host_stalls"] = {"ecu": _stalls(lateness)}
    if sim_late := sim.get("lateness"):
        summary["sim_tick_lateness_ms"] = {k: sim_late[k] for k in ("p50_ms", "p99_ms", "max_ms")}
        summary["sim_deadline_misses"] = sim_late["deadline_misses"]
        summary.setdefault("host_stalls", {})["sim"] = _stalls(sim_late)
    if rt := sim.get("round_trip_ms"):
        summary["round_trip_ms"] = rt
    if (dtcs := stored_in(nvm or out / NVM)) is not None:  # the ECU's fault memory as its NVM file holds it at the end
        summary["dtcs"] = dtcs
    write_json(out / "summary.json", summary)
    if st and with_plot:
        plot(out / "run.png", st, et)
    return summary


def brake_sources(t: np.ndarray, source: np.ndarray) -> tuple[int, int, float | None]:
    """Who had the brake, from the simulator's trace (``t`` [s], ``source``: 0 the ECU's command, 1 the driver's):
    the ticks on the driver's pressure before the ECU's first valid command (start-up: no stream yet, so no
    fallback), the ticks on it after (a valid stream lost: the fallback), and when the ECU first had it [s]
    (None: never)."""
    ecu = np.flatnonzero(source == 0)
    if not ecu.size:
        return int(source.size), 0, None
    first = int(ecu[0])
    return first, int(np.count_nonzero(source[first:] == 1)), float(t[first])


def plot_run(out: Path) -> None:
    """out/run.png from the run's traces, if the simulator left one."""
    if (out / "sim_trace.csv").exists():
        st = read_trace(out / "sim_trace.csv")
        et = read_trace(out / "ecu_trace.csv") if (out / "ecu_trace.csv").exists() else {}
        if st:
            plot(out / "run.png", st, et)


def plotting():
    """matplotlib's pyplot on the Agg backend: imported on first use (most of a second), so that ``absim run``
    can import it while the nodes run, before it has anything to plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot(path: Path, st: dict, et: dict) -> None:
    """run.png: the quarter car's speeds, slip, pressure and road, or the four-wheel car's (``plot_car``)."""
    if "x3" not in st:
        return plot_car(path, st, et)
    plt = plotting()

    fig, axs = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    a = axs[0, 0]
    a.plot(st["t"], st["v"], label="v")
    a.plot(st["t"], st["v"] + st["x3"], label="r omega")
    if "v_hat" in et:  # the ECU's signals where its firmware has them
        a.plot(et["t"], et["v_hat"], "--", label="v_hat (ECU)")
    a.set(title="speeds (m/s)")
    a.legend()
    a = axs[0, 1]
    a.plot(st["t"], st["slip"], label="slip")
    if "s_hat" in et:
        a.plot(et["t"], et["s_hat"], "--", label="target s_hat")
    if "slip_hat" in et:
        a.plot(et["t"], et["slip_hat"], ":", label="slip estimate")
    a.set(title="slip", ylim=(-0.05, 1.05))
    a.legend()
    a = axs[1, 0]
    a.plot(st["t"], st["pb_applied"], label="applied")
    a.plot(st["t"], st["driver_pb"], ":", label="driver demand")
    a.set(title="brake pressure (Pa)", xlabel="time (s)")
    a.legend()
    a = axs[1, 1]
    a.plot(st["t"], st["theta"], label="theta")
    if "theta_hat" in et:
        a.plot(et["t"], et["theta_hat"], "--", label="theta_hat (ECU)")
    a.set(title="road condition", xlabel="time (s)")
    a.legend()
    for ax in axs.flat:
        ax.grid(True)
    fig.tight_layout()
    with atomic_output(path) as tmp:  # written beside and renamed over: a link at run.png is replaced, not followed
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def plot_car(path: Path, st: dict, et: dict) -> None:
    """run.png of the four-wheel car: its wheels' speeds and slips, the pressures, and its path with the steering."""
    from vehicle_sim.car_params import WHEELS

    plt = plotting()
    fig, axs = plt.subplots(2, 2, figsize=(11, 7))
    a = axs[0, 0]
    a.plot(st["t"], st["v"], "k", label="v")
    for w in WHEELS:
        a.plot(st["t"], st[f"omega_{w}"] * (st["v"][0] / max(st[f"omega_{w}"][0], 1e-9)), label=f"r omega {w}")
    if "v_hat" in et:
        a.plot(et["t"], et["v_hat"], "--", label="v_hat (ECU)")
    a.set(title="speeds (m/s)")
    a.legend(fontsize=7)
    a = axs[0, 1]
    for w in WHEELS:
        a.plot(st["t"], st[f"slip_{w}"], label=w)
    a.set(title="slip", ylim=(-0.05, 1.05))
    a.legend(fontsize=7)
    a = axs[1, 0]
    for w in WHEELS:
        a.plot(st["t"], st[f"pb_applied_{w}"], label=f"applied {w}")
    a.plot(st["t"], st["driver_pb"], ":", label="driver demand")
    a.set(title="brake pressure (Pa)", xlabel="time (s)")
    a.legend(fontsize=7)
    a = axs[1, 1]
    a.plot(st["x"], st["y"], label="path of the centre of gravity")
    a.set(title="path (m); steering wheel (rad) over time on the right axis", xlabel="X (m)")
    b = a.twiny()
    b.plot(st["t"], st["sw"], "C1", label="steering wheel")
    b.set(xlabel="time (s)")
    a.legend(fontsize=7, loc="lower left")
    for ax in axs.flat:
        ax.grid(True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
