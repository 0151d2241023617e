"""A campaign's runs on a worker: each run one firmware on one point, on the compiled closed loop, scored as the
scoreboard scores a row (``tools.scoreboard.board``), and returned as a row of the campaign's table. A point of a
two-track scenario runs in the car's compiled loop and is scored as the car's scoreboard scores it
(``tools.scoreboard.car_board``: its four-wheel limit, each wheel's lock, the lateral deviation, the steering
correction, the speed reference's error; no oracle).

A run that fails (a drawn value the scenario refuses, a plant that does not converge, a firmware that
raises) is a row with status ``failed`` and its error, never a failed batch. The points of a batch are
built once for all their firmwares, their limit (and, with the oracle, their best constant slip) computed
once. ``warm_up`` runs in each worker as it joins: a few ticks of every firmware the spec names, so that numba
compiles the closed loop with each (or loads it from its disk cache) before the first task.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from pathlib import Path

from dbc.base.errors import AbsimError, one_line
from dbc.base.scenario_file import load_scenario, table, vehicle_model
from tools.campaign.spec import Run, scenario_doc
from tools.scoreboard.board import ORACLE_GAIN, ROW_FIELDS, Case, case_of, row_figures, run_row
from tools.scoreboard.car_board import CAR_ROW_FIELDS, CarCase, car_case_of, car_row

#: the scoreboard's figures, one column each (``tools.scoreboard.board`` says what each is)
METRICS = tuple(f for f in ROW_FIELDS if f not in ("scenario", "firmware", "variant"))
#: the car's scoreboard's (``tools.scoreboard.car_board``)
CAR_METRICS = tuple(f for f in CAR_ROW_FIELDS if f not in ("scenario", "firmware"))
STATUS_OK, STATUS_FAILED = "ok", "failed"


@functools.lru_cache(maxsize=64)
def _base(path: str) -> tuple[dict, str]:
    return load_scenario(Path(path))


def is_car(scenario_path: str, values: dict | None = None) -> bool:
    """Whether the scenario file (with a run's ``values`` set: it may vary ``vehicle.model``) runs the two-track
    car."""
    base, origin = _base(scenario_path)
    model = (values or {}).get("vehicle.model", table(base, "vehicle", origin).get("model"))
    return vehicle_model({"vehicle": {"model": model}} if model is not None else {}, origin) == "two-track"


def metrics(scenario_paths: Sequence[str]) -> tuple[str, ...]:
    """The table's figures for a campaign on these scenario files: the quarter car's (``METRICS``) where one is
    a quarter car's, then the car's (``CAR_METRICS``) that those lack, where one is a car's."""
    cars = {is_car(p) for p in scenario_paths}
    out = METRICS if False in cars else ()
    return out + tuple(m for m in CAR_METRICS if m not in out) if True in cars else out


def _car_point(run: Run) -> CarCase:
    base, origin = _base(run.scenario_path)
    return car_case_of(run.scenario, scenario_doc(run, base), f"{origin} (campaign point {run.point})")


def _point(run: Run, oracle: bool) -> tuple[Case, float, tuple[float | None, float | None]]:
    """The case of ``run``'s point, its limit, and (with ``oracle``) the oracle's slip and distance."""
    from ecu.firmwares.full_state_smc import FullStateSmc, FullStateTuning
    from tools.loop.limits import limit_distance
    from tools.loop.limits import oracle as best_constant_slip

    base, origin = _base(run.scenario_path)
    c = case_of(
        run.scenario, Path(run.scenario_path), scenario_doc(run, base), f"{origin} (campaign point {run.point})"
    )
    limit = limit_distance(c.cfg)
    best: tuple[float | None, float | None] = (None, None)
    if oracle:
        cal, limits = c.cfg.calibration, c.cfg.limits
        held = dataclasses.replace(cal, controller=dataclasses.replace(cal.controller, m1=ORACLE_GAIN, m2=ORACLE_GAIN))
        best = best_constant_slip(c.cfg, lambda s: FullStateSmc(held, limits, FullStateTuning(constant_slip=s)))
    return c, limit, best


def _row(run: Run) -> dict:
    """``run``'s row before it ran: its point's values and seed, status ok, no figures yet."""
    return {
        "run": run.index,
        "point": run.point,
        "scenario": run.scenario,
        "firmware": run.firmware,
        **run.values,
        "seed": run.seed,
        "status": STATUS_OK,
        "error": None,
        **dict.fromkeys(METRICS),
        **dict.fromkeys(CAR_METRICS),
    }


def lost_rows(runs: Sequence[Run], cause: str) -> list[dict]:
    """The failed rows of runs whose worker process died under them or that ran past their bound (``cause``, from
    ``tools.engine.cluster.Engine.map``): each names its firmware, its point and the cause."""
    return [
        {**_row(r), "status": STATUS_FAILED, "error": f"firmware {r.firmware} at point {r.point}: {cause}"}
        for r in runs
    ]


def run_batch(runs: Sequence[Run], oracle: bool = False) -> list[dict]:
    """The rows of ``runs`` (in their order), each with its figures or its error."""
    points: dict[int, tuple | BaseException] = {}
    rows = []
    for run in runs:
        row = _row(run)
        try:
            car = is_car(run.scenario_path, run.values)
            if run.point not in points:
                try:
                    points[run.point] = _car_point(run) if car else _point(run, oracle)
                except Exception as e:  # the point's error is every one of its firmwares' row
                    points[run.point] = e
            got = points[run.point]
            if isinstance(got, BaseException):
                raise got
            if isinstance(got, CarCase):
                row.update(car_row(got, run.firmware))
                rows.append(row)
                continue
            c, limit, (slip, best) = got
            fig = row_figures(run_row(c, run.firmware), c.cfg.calibration.controller.tick, c.cfg.v_stop)
            d = fig["stop_distance_m"]
            row.update(
                {k: fig[k] for k in METRICS if k in fig},
                limit_distance_m=limit,
                oracle_distance_m=best,
                oracle_slip=slip,
                ratio_to_limit=d / limit if d is not None else None,
            )
        except Exception as e:  # a failed run is a row with its error
            text = str(e) if isinstance(e, AbsimError) else f"{type(e).__name__}: {e}"
            row.update(status=STATUS_FAILED, error=one_line(text, 500))
        rows.append(row)
    return rows


def warm_up(scenario_paths: Sequence[str], firmwares: Sequence[str], oracle: bool) -> None:
    """Compile (or load from numba's cache) the closed loop with each firmware, in this process, once, the quarter
    car's and the car's as the scenarios need; and the limit's table of the first scenario's tyre of each
    (``tools.loop.limits.peak_table``)."""
    from dataclasses import replace

    from tools.loop.car_loop import run_car_loop, scenario_car_loop
    from tools.loop.limits import peak_table

    names = list(firmwares) + (["full-state-smc"] if oracle else [])
    quarter = [p for p in scenario_paths if not is_car(p)]
    if quarter:
        base, origin = _base(quarter[0])
        c = case_of("warm-up", Path(quarter[0]), base, origin)
        peak_table(c.cfg.plant)
        c = replace(c, cfg=replace(c.cfg, t_end=0.01))
        for fw in names:
            try:
                run_row(c, fw)
            except Exception:  # the run itself will say what is wrong, in its row
                pass
    car = [p for p in scenario_paths if is_car(p)]
    if car:  # the car's loop with each firmware (the oracle is the quarter car's alone)
        base, origin = _base(car[0])
        for fw in firmwares:
            try:
                cfg, fw4 = scenario_car_loop(base, origin, fw)
                peak_table(cfg.car.car.plant)
                run_car_loop(replace(cfg, t_end=0.01), fw4)
            except Exception:
                pass
