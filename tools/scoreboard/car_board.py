"""The scoreboard on four wheels: every firmware on the two-track scenarios of the library, against the four-wheel
physical limit (``tools.loop.car_limit``: every wheel at its own friction peak under its own load, yaw left free).

A row is one firmware on one car scenario, run in the compiled car loop (``tools.loop.car_loop``) as the scenario
describes it (its car, road, lane, driver and ECU), read as the regulation's runs are (``tools.regulation.runs``)
from the brake's application on (``car_limit.brake_start``: the instant the driver's demand leaves 0). Its
figures (``CAR_ROW_FIELDS``):

- ``stop_distance_m``: from the brake's application until the speed over the ground is below the scenario's
  v_stop (None: it did not stop);
- ``limit_distance_m``, ``ratio_to_limit``: the four-wheel limit, from the same instant, and the stop over it. A
  car that leaves its lane onto the other surface may beat it: its lateral deviation says so;
- ``lock_time_<wheel>_s``: each wheel's time with its slip above ``board.LOCK_SLIP`` while the car is faster
  than ``board.LOCK_V`` (the quarter car's scoreboard's lock); ``lock_time_s`` the longest of the four;
- ``lateral_deviation_max_m``: the largest distance of the centre of gravity from the lane's centre line;
- ``steering_first_2s_deg``, ``steering_max_deg``: the largest steering wheel correction from its angle at the
  brake's application, in the first 2 s and over the stop (UN R13-H Annex 6 §5.3.7's figure);
- ``v_ref_error_max_mps``: the vehicle layer's speed reference's largest error against the true speed while the
  car is faster than ``LOCK_V``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from dbc.base.scenario_file import load_scenario
from tools.loop.car_limit import brake_start, car_limit_distance
from tools.loop.car_loop import run_car_loop, scenario_car_loop
from tools.regulation.procedures import steering_correction
from tools.regulation.runs import Run, run, stop_trace
from tools.scoreboard.board import LOCK_SLIP, LOCK_V, SCENARIOS_DIR, to_csv
from vehicle_sim.car_params import WHEELS

#: The library's two-track scenarios (``tools/scenarios/<name>.toml``, ``[vehicle] model = "two-track"``)
CAR_LIBRARY = (
    "straight-100",
    "split-mu-50",
    "split-mu",
    "mu-jump-high-low",
    "mu-jump-low-high",
    "ice-patch-left",
    "brake-in-turn",
)
CAR_ROW_FIELDS = (
    "scenario",
    "firmware",
    "stop_distance_m",
    "limit_distance_m",
    "ratio_to_limit",
    "lock_time_s",
    *(f"lock_time_{w}_s" for w in WHEELS),
    "lateral_deviation_max_m",
    "steering_first_2s_deg",
    "steering_max_deg",
    "v_ref_error_max_mps",
)


class CarCase(NamedTuple):
    """A car scenario as the car loop runs it, its v_stop [m/s] and its four-wheel limit [m]."""

    scenario: str
    doc: dict
    origin: str
    v_stop: float
    limit_m: float


def car_case(name: str, path: Path | None = None) -> CarCase:
    """The car scenario ``name`` of the library (or the file ``path``) and its limit."""
    doc, origin = load_scenario(path or SCENARIOS_DIR / f"{name}.toml")
    return car_case_of(name, doc, origin)


def car_case_of(name: str, doc: dict, origin: str) -> CarCase:
    """The case a loaded car scenario describes, its limit from the car's state at the brake's application (the
    car run until then: no brake acts before it, so every firmware's car is there alike); ``absim campaign``'s
    runs."""
    cfg, fw = scenario_car_loop(doc, origin, "no-abs")
    t_brake = brake_start(cfg.driver)
    v, s = cfg.v0, 0.0
    if t_brake > 0.0:
        w = run_car_loop(dataclasses.replace(cfg, t_end=t_brake), fw).world
        v, s = math.hypot(w["vx"][-1], w["vy"][-1]), float(w["distance"][-1])
    return CarCase(name, doc, origin, cfg.v_stop, car_limit_distance(cfg, v, s))


def car_row(c: CarCase, firmware: str) -> dict:
    """The figures (module docstring) of firmware ``firmware`` (a built-in name or a spec) on the car case ``c``."""
    r = run(c.doc, c.origin, firmware)
    drv = scenario_car_loop(c.doc, c.origin, "no-abs")[0].driver
    return car_row_figures(r._replace(t_brake=brake_start(drv)), c.v_stop, c.limit_m)


def car_row_figures(r: Run, v_stop: float, limit_m: float) -> dict:
    """The figures of one car run (module docstring)."""
    tr = stop_trace(r)
    dt = float(tr.t[1] - tr.t[0]) if tr.t.size > 1 else 0.0
    fast = tr.v > LOCK_V
    stopped = bool(tr.v[-1] < v_stop)
    d = float(tr.distance[-1]) if stopped else None
    steer = steering_correction(tr)
    locks = {
        f"lock_time_{w}_s": float(np.sum((tr.wheel_slip[:, i] > LOCK_SLIP) & fast) * dt) for i, w in enumerate(WHEELS)
    }
    k0 = r.result.rows["t"].size - tr.t.size
    err = np.abs(r.result.rows["v_ref_error"][k0:][fast])
    err = err[np.isfinite(err)]
    return {
        "stop_distance_m": d,
        "limit_distance_m": limit_m,
        "ratio_to_limit": d / limit_m if d is not None else None,
        "lock_time_s": max(locks.values()),
        **locks,
        "lateral_deviation_max_m": float(np.max(np.abs(tr.lateral_deviation))),
        "steering_first_2s_deg": steer.first_deg,
        "steering_max_deg": steer.all_deg,
        "v_ref_error_max_mps": float(err.max()) if err.size else None,
    }


def score_car_case(c: CarCase, firmwares: Sequence[str]) -> list[dict]:
    """Every firmware's row on the car case ``c``."""
    return [{"scenario": c.scenario, "firmware": fw, **car_row(c, fw)} for fw in firmwares]


def to_car_markdown(rows: list[dict], firmwares: Sequence[str]) -> str:
    """The car's table: per scenario, each firmware's stop / limit, its locks, its lateral deviation and steering
    correction (first 2 s / all) and its speed reference's error."""
    by = {(r["scenario"], r["firmware"]): r for r in rows}
    scen = list(dict.fromkeys(r["scenario"] for r in rows))
    out = [
        "| scenario | limit (m) | " + " | ".join(firmwares) + " |",
        "|---|---|" + "---|" * len(firmwares),
    ]
    for s in scen:
        cells = []
        for fw in firmwares:
            r = by.get((s, fw))
            if r is None or r["ratio_to_limit"] is None:
                cells.append("no stop")
                continue
            locks = [w for w in WHEELS if r[f"lock_time_{w}_s"]]
            lock = f" lock {','.join(locks)} {max(r[f'lock_time_{w}_s'] for w in locks):.2f} s;" if locks else ""
            err = r["v_ref_error_max_mps"]
            cells.append(
                f"{r['ratio_to_limit']:.3f} ({lock} y {r['lateral_deviation_max_m']:.2f} m; sw "
                f"{r['steering_first_2s_deg']:.0f}/{r['steering_max_deg']:.0f}°; v_ref "
                f"{'-' if err is None or not math.isfinite(err) else f'{err:.2f}'} m/s)".replace("( ", "(")
            )
        out.append(f"| {s} | {by[s, firmwares[0]]['limit_distance_m']:.1f} | " + " | ".join(cells) + " |")
    out += [
        "",
        "The two-track car: stopping distance from the brake's application / the four-wheel limit (every wheel at its "
        "own friction peak under its own load, yaw left free); lock: the wheels with slip > 0.5 while v > 3 m/s and "
        "the longest such time; y: the largest lateral deviation from the lane's centre line; sw: the largest "
        "steering wheel correction in the first 2 s / over the stop; v_ref: the speed reference's largest error "
        "while v > 3 m/s.",
    ]
    return "\n".join(out) + "\n"


def to_car_csv(rows: list[dict]) -> str:
    """The car's rows as csv (``CAR_ROW_FIELDS``)."""
    return to_csv(rows, CAR_ROW_FIELDS)
