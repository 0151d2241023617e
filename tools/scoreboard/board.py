"""The scoreboard: every firmware on every scenario of the library, against the physical limit and the oracle.

A row is one firmware on one scenario and plant variant, run on the compiled closed loop
(``tools.loop.closed_loop``) exactly as the scenario describes it: its plant, road, driver, tick, actuator, sensor
and the ECU's calibration, the DBC's quantization and the supervisor. Its figures (``ROW_FIELDS``):

- ``stop_distance_m``: the distance when the vehicle is slower than the scenario's v_stop;
- ``limit_distance_m``, ``oracle_distance_m`` (and ``oracle_slip``): ``tools.loop.limits``;
- ``ratio_to_limit``: stop_distance_m / limit_distance_m;
- ``lock_time_s``: the time with the true slip above 0.5 while v > 3 m/s;
- ``max_slip_after_sliding``: the largest true slip (v > 3 m/s) after the firmware first holds the wheel,
  that is after its |sigma| first falls below 0.01 m/s (firmwares with a sliding surface) or after the slip
  first exceeds 0.05 (the others);
- ``pb_total_variation``: the sum of |change| of the applied pressure over the stop [Pa];
- ``v_hat_rmse``, ``theta_hat_rmse``: the estimates' rms error while v > 3 m/s, where the firmware has them.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dbc.base.scenario_file import load_scenario
from dbc.node.runtime import atomic_output, write_text_atomic
from ecu.firmwares.full_state_smc import FullStateSmc, FullStateTuning
from ecu.interface import load_firmware
from tools.loop.closed_loop import LoopConfig, LoopResult, run_loop
from tools.loop.limits import limit_distance, oracle
from tools.loop.scenario import scenario_loop

SCENARIOS_DIR = Path(__file__).parents[1] / "scenarios"
#: The scenario library (``tools/scenarios/<name>.toml``), each run on the average-lumped plant ...
LIBRARY = (
    "dry",
    "wet",
    "icy",
    "default",
    "dry-to-icy-step",
    "icy-to-dry-step",
    "dry-to-icy-ramp",
    "icy-to-dry-ramp",
    "checkerboard",
    "start-15",
    "start-40",
    "wheel-noise",
    "tooth-quantization",
    "tick-10ms",
    "actuator-lag",
    "kb-plus-20",
    "kb-minus-20",
    "mass-plus-20",
    "mass-minus-20",
)
#: ... and these also on the paper's lumped plant
MAIN = ("dry", "wet", "icy", "default", "dry-to-icy-ramp", "icy-to-dry-ramp")
#: The firmwares, in the table's order (``ecu.interface.BUILTIN`` names)
FIRMWARES = ("no-abs", "rule-based", "slip-pi", "full-state-smc", "observer-smc", "peak-seeking")
ROW_FIELDS = (
    "scenario",
    "firmware",
    "variant",
    "stop_distance_m",
    "limit_distance_m",
    "oracle_distance_m",
    "oracle_slip",
    "ratio_to_limit",
    "lock_time_s",
    "max_slip_after_sliding",
    "pb_total_variation",
    "v_hat_rmse",
    "theta_hat_rmse",
)
ORACLE_GAIN = 100.0  #: m1 = m2 of the SMC that holds the oracle's slip [1/s, m/s^2]
LOCK_SLIP, LOCK_V = 0.5, 3.0  #: a wheel counts as locking above this slip, while faster than this [m/s]


@dataclasses.dataclass(frozen=True)
class Case:
    """A scenario on a plant variant, as the closed loop runs it."""

    scenario: str
    variant: str
    path: Path
    cfg: LoopConfig  #: without a firmware
    doc: dict
    origin: str


def case(name: str, variant: str, path: Path | None = None) -> Case:
    """The scenario ``name`` of the library (or the file ``path``) on ``variant``'s plant."""
    path = path or SCENARIOS_DIR / f"{name}.toml"
    doc, origin = load_scenario(path)
    doc = {**doc, "vehicle": {**doc.get("vehicle", {}), "variant": variant}}
    return case_of(name, path, doc, origin)


def case_of(name: str, path: Path, doc: dict, origin: str) -> Case:
    """The case a loaded scenario document describes (its own plant variant); ``absim campaign``'s runs."""
    cfg = scenario_loop(doc, origin)
    return Case(name, cfg.plant.variant, path, cfg, doc, origin)


def run_row(c: Case, firmware: str) -> LoopResult:
    """Firmware ``firmware`` (a built-in name or a spec) on case ``c``."""
    cal, limits = c.cfg.calibration, c.cfg.limits
    return run_loop(dataclasses.replace(c.cfg, firmware=load_firmware(firmware, cal, limits)))


def _rms(a: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(a**2))) if a.size and np.all(np.isfinite(a)) else None


def row_figures(r: LoopResult, dt: float, v_stop: float) -> dict:
    """The figures of one run (module docstring) but the limit's and the oracle's."""
    v, slip = r.x[:, 1], r.slip
    fast = v > LOCK_V
    stopped = v[-1] < v_stop
    sigma = r.sigma
    if np.all(np.isnan(sigma)):
        held = np.flatnonzero(slip > 0.05)
    else:
        held = np.flatnonzero(np.abs(np.nan_to_num(sigma, nan=np.inf)) < 0.01)
    after = slip[held[0] :][fast[held[0] :]] if held.size else np.zeros(0)
    out = {
        "stop_distance_m": float(r.x[-1, 3]) if stopped else None,
        "lock_time_s": float(np.sum((slip > LOCK_SLIP) & fast) * dt),
        "max_slip_after_sliding": float(after.max()) if after.size else None,
        "pb_total_variation": float(np.abs(np.diff(r.pb_applied)).sum()),
        "v_hat_rmse": None,
        "theta_hat_rmse": None,
    }
    if "v_hat" in r.signals:
        out["v_hat_rmse"] = _rms((r.signals["v_hat"] - v)[fast])
    if "theta_hat" in r.signals:
        out["theta_hat_rmse"] = _rms((r.signals["theta_hat"] - r.theta)[fast])
    return out


def score_case(c: Case, firmwares: Sequence[str] = FIRMWARES) -> list[dict]:
    """Every firmware's row on case ``c``, with its limit and oracle."""
    limit = limit_distance(c.cfg)
    cal, limits = c.cfg.calibration, c.cfg.limits
    # reaching gains that hold the slip on either plant (the paper's 5 or 10 do not on the average-lumped one)
    held = dataclasses.replace(cal, controller=dataclasses.replace(cal.controller, m1=ORACLE_GAIN, m2=ORACLE_GAIN))
    slip, best = oracle(c.cfg, lambda s: FullStateSmc(held, limits, FullStateTuning(constant_slip=s)))
    rows = []
    for fw in firmwares:
        r = run_row(c, fw)
        fig = row_figures(r, c.cfg.calibration.controller.tick, c.cfg.v_stop)
        d = fig["stop_distance_m"]
        rows.append(
            {
                "scenario": c.scenario,
                "firmware": fw,
                "variant": c.variant,
                "stop_distance_m": d,
                "limit_distance_m": limit,
                "oracle_distance_m": best,
                "oracle_slip": slip,
                "ratio_to_limit": d / limit if d is not None else None,
                **{k: fig[k] for k in ROW_FIELDS if k in fig and k != "stop_distance_m"},
            }
        )
    return rows


def cases(scenarios: Sequence[str] = LIBRARY, main: Sequence[str] = MAIN) -> list[Case]:
    return [case(s, "average") for s in scenarios] + [case(s, "lumped") for s in main if s in scenarios]


def scoreboard(all_cases: Sequence[Case], firmwares: Sequence[str] = FIRMWARES, progress=None) -> dict:
    """Every firmware on every case: {"rows": [...], "wall_s": ...}."""
    t0 = time.perf_counter()
    rows = []
    for i, c in enumerate(all_cases):
        rows.extend(score_case(c, firmwares))
        if progress:
            progress(i + 1, len(all_cases), c)
    return {"rows": rows, "wall_s": time.perf_counter() - t0, "firmwares": list(firmwares)}


# -- outputs ---------------------------------------------------------------------------------------------


def _fmt(v, digits: int = 3) -> str:
    return "" if v is None else f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def to_csv(rows: list[dict], fields: Sequence[str] = ROW_FIELDS) -> str:
    """The rows as csv, a column per field (None: empty)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in fields})
    return buf.getvalue()


def summary(rows: list[dict], ours: str = "peak-seeking", rule: str = "rule-based") -> dict:
    """The figures the issue's goals are stated in, on the average-lumped plant."""
    avg = [r for r in rows if r["variant"] == "average"]
    by = {(r["scenario"], r["firmware"]): r for r in avg}
    scen = sorted({r["scenario"] for r in avg}, key=lambda s: LIBRARY.index(s) if s in LIBRARY else 99)
    ratios = [by[s, ours]["ratio_to_limit"] for s in scen if (s, ours) in by]
    vs_rule = [
        by[s, ours]["stop_distance_m"] / by[s, rule]["stop_distance_m"]
        for s in scen
        if (s, ours) in by and (s, rule) in by and by[s, rule]["stop_distance_m"] and by[s, ours]["stop_distance_m"]
    ]
    obs_full = {
        s: by[s, "observer-smc"]["stop_distance_m"] / by[s, "full-state-smc"]["stop_distance_m"]
        for s in scen
        if (s, "observer-smc") in by
        and (s, "full-state-smc") in by
        and by[s, "observer-smc"]["stop_distance_m"]
        and by[s, "full-state-smc"]["stop_distance_m"]
    }
    ok = [x for x in ratios if x is not None]
    return {
        "ours": ours,
        "ours_ratio_to_limit_max": max(ok) if ok else None,
        "ours_ratio_to_limit_median": float(np.median(ok)) if ok else None,
        "ours_stopped_everywhere": len(ok) == len(ratios),
        "ours_vs_rule_based_max": max(vs_rule) if vs_rule else None,
        "ours_vs_rule_based_mean": float(np.mean(vs_rule)) if vs_rule else None,
        "ours_lock_time_max_s": max((by[s, ours]["lock_time_s"] for s in scen if (s, ours) in by), default=None),
        "observer_over_full_state": obs_full,
    }


def to_markdown(board: dict) -> str:
    """The table: per scenario and variant, each firmware's stop / limit (a lock marked), then the summary."""
    rows, fws = board["rows"], board["firmwares"]
    by = {(r["scenario"], r["variant"], r["firmware"]): r for r in rows}
    keys = list(dict.fromkeys((r["scenario"], r["variant"]) for r in rows))
    out = [
        "| scenario | plant | limit (m) | oracle (m) | " + " | ".join(fws) + " |",
        "|---|---|---|---|" + "---|" * len(fws),
    ]
    for s, v in keys:
        first = by[s, v, fws[0]]
        cells = []
        for fw in fws:
            r = by.get((s, v, fw))
            if r is None or r["ratio_to_limit"] is None:
                cells.append("no stop")
                continue
            cells.append(
                f"{r['ratio_to_limit']:.3f}" + (f" (lock {r['lock_time_s']:.2f} s)" if r["lock_time_s"] else "")
            )
        out.append(
            f"| {s} | {v} | {first['limit_distance_m']:.1f} | {first['oracle_distance_m']:.1f} | "
            + " | ".join(cells)
            + " |"
        )
    sm = summary(rows)
    out += [
        "",
        "Stopping distance / the physical limit; (lock t): time with slip > 0.5 while v > 3 m/s.",
        "",
        f"On the average-lumped plant, {sm['ours']}: at most {_fmt(sm['ours_ratio_to_limit_max'])} of the limit "
        f"(median {_fmt(sm['ours_ratio_to_limit_median'])}), lock time at most "
        f"{_fmt(sm['ours_lock_time_max_s'])} s; its distance / the rule-based ABS's: at most "
        f"{_fmt(sm['ours_vs_rule_based_max'])}, mean {_fmt(sm['ours_vs_rule_based_mean'])}. "
        f"The scoreboard ran in {board['wall_s']:.0f} s.",
    ]
    return "\n".join(out) + "\n"


def to_png(board: dict, path: Path) -> None:
    """The chart: distance / limit per scenario (average-lumped plant), one bar per firmware."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, fws = board["rows"], board["firmwares"]
    avg = [r for r in rows if r["variant"] == "average"]
    scen = list(dict.fromkeys(r["scenario"] for r in avg))
    by = {(r["scenario"], r["firmware"]): r["ratio_to_limit"] for r in avg}
    fig, ax = plt.subplots(figsize=(max(10, 0.75 * len(scen)), 5))
    width = 0.8 / len(fws)
    for j, fw in enumerate(fws):
        vals = [by.get((s, fw)) or math.nan for s in scen]
        ax.bar(np.arange(len(scen)) + (j - (len(fws) - 1) / 2) * width, vals, width, label=fw)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhline(1.03, color="k", lw=0.8, ls="--")
    ax.set_xticks(np.arange(len(scen)), scen, rotation=45, ha="right")
    ax.set_ylim(0.95, 1.6)
    ax.set_ylabel("stopping distance / physical limit")
    ax.set_title("absim bench control: the average-lumped plant (dashed: 1.03)")
    ax.legend(ncol=3, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")  # a temporary name has no .png
    plt.close(fig)


def write(board: dict, out: Path, tail: str = "", more: dict[str, str] | None = None) -> list[Path]:
    """scoreboard.json, scoreboard.csv, scoreboard.md (``tail`` after its table: the car's,
    ``tools.scoreboard.car_board``) and scoreboard.png in ``out``, and the files ``more`` gives by name, each
    written whole."""
    out.mkdir(parents=True, exist_ok=True)
    files = {
        "scoreboard.json": json.dumps({**board, "summary": summary(board["rows"])}, indent=1) + "\n",
        "scoreboard.csv": to_csv(board["rows"]),
        "scoreboard.md": to_markdown(board) + (f"\n{tail}" if tail else ""),
        **(more or {}),
    }
    for name, text in files.items():
        write_text_atomic(out / name, text)
    with atomic_output(out / "scoreboard.png") as tmp:
        to_png(board, tmp)
    return [*(out / name for name in files), out / "scoreboard.png"]
