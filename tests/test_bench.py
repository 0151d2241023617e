"""The physical limit, the oracle and ``absim bench control``: the files it writes, read back, and a row on the bus."""

from __future__ import annotations

import csv
import json
import subprocess

import numpy as np
import pytest

from tools.loop.limits import peak_table
from tools.paper.slip_study import stopping_distance
from tools.scoreboard.board import ROW_FIELDS, case, row_figures, run_row, score_case
from tools.scoreboard.car_board import CAR_ROW_FIELDS
from vehicle_sim.params import PlantParams


def test_the_limit_is_the_peak_at_every_instant_and_bounds_every_firmware():
    """On a constant road the limit is ideal slip control at the peak slip of each speed: within 0.2 % of
    ``slip_study``'s ideal slip control at the oracle's constant slip (the peak hardly moves with v; the
    bristles' lag behind their steady state gives the constant slip 0.06 %); the oracle, in the closed loop
    with the wheel, and every firmware stop longer than the limit."""
    c = case("wet", "average")
    rows = {r["firmware"]: r for r in score_case(c, ("observer-smc", "peak-seeking"))}
    limit = rows["peak-seeking"]["limit_distance_m"]
    ideal = stopping_distance(lambda v: rows["peak-seeking"]["oracle_slip"], 2.5, c.cfg.plant, v0=30.0, v_end=0.5)
    assert limit == pytest.approx(ideal, rel=2e-3)
    assert limit < rows["peak-seeking"]["oracle_distance_m"] < rows["observer-smc"]["stop_distance_m"]
    assert rows["peak-seeking"]["stop_distance_m"] > limit
    assert 0.2 < rows["peak-seeking"]["oracle_slip"] < 0.4  # the average-lumped plant's wet peak (docs/paper.md)


def test_the_peak_table_is_the_plants_steady_peak():
    lumped, avg = peak_table(PlantParams()), peak_table(PlantParams(variant="average"))
    # the lumped plant's steady mu falls with slip: its peak is the static friction mu_s / theta at s -> 0
    assert lumped[60, 0] == pytest.approx(1.55 / 0.5, rel=5e-3)
    assert np.all(avg[1:] < lumped[1:])  # from v = 0.5 m/s, where every stop ends


def test_bench_control_writes_the_scoreboard(tmp_path, absim):
    res = subprocess.run(
        [
            absim,
            "bench",
            "control",
            "--scenarios",
            "dry,split-mu-50",
            "--firmwares",
            "rule-based,peak-seeking",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    board = json.loads((tmp_path / "scoreboard.json").read_text())
    rows = board["rows"]
    assert [(r["scenario"], r["variant"], r["firmware"]) for r in rows] == [
        ("dry", "average", "rule-based"),
        ("dry", "average", "peak-seeking"),
        ("dry", "lumped", "rule-based"),
        ("dry", "lumped", "peak-seeking"),
    ]
    for r in rows:
        assert set(r) == set(ROW_FIELDS)
        assert r["ratio_to_limit"] == pytest.approx(r["stop_distance_m"] / r["limit_distance_m"])
    with open(tmp_path / "scoreboard.csv") as f:
        back = list(csv.DictReader(f))
    assert [float(r["stop_distance_m"]) for r in back] == [r["stop_distance_m"] for r in rows]
    md = (tmp_path / "scoreboard.md").read_text()
    assert "| dry | average |" in md and "rule-based" in md
    assert (tmp_path / "scoreboard.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    by = {(r["variant"], r["firmware"]): r for r in rows}
    assert by["average", "peak-seeking"]["lock_time_s"] == 0.0
    assert by["average", "peak-seeking"]["stop_distance_m"] < by["average", "rule-based"]["stop_distance_m"]
    assert board["summary"]["ours_vs_rule_based_max"] < 1.0
    # the car's rows: beside the quarter car's, in their own csv and table, against the four-wheel limit
    car = board["car_rows"]
    assert [(r["scenario"], r["firmware"]) for r in car] == [
        ("split-mu-50", "rule-based"),
        ("split-mu-50", "peak-seeking"),
    ]
    with open(tmp_path / "scoreboard_car.csv") as f:
        car_back = list(csv.DictReader(f))
    assert tuple(car_back[0]) == CAR_ROW_FIELDS
    for r, b in zip(car, car_back, strict=True):
        assert (
            float(b["ratio_to_limit"])
            == r["ratio_to_limit"]
            == pytest.approx(r["stop_distance_m"] / r["limit_distance_m"])
        )
        assert 0.0 < r["steering_first_2s_deg"] <= r["steering_max_deg"]  # the driver steers against the yaw
        assert r["lateral_deviation_max_m"] > 0.0 and r["v_ref_error_max_mps"] >= 0.0
        assert r["ratio_to_limit"] > 1.0  # the car keeps its lane: the limit bounds it
    assert "| split-mu-50 |" in md and "four-wheel limit" in md


def test_bench_control_checks_a_row_on_the_bus(tmp_path, absim):
    """The rule-based ABS through ``absim run`` (processes, the default bus) stops where the closed loop does."""
    res = subprocess.run(
        [absim, "bench", "control", "--bus", "start-15:rule-based", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert "(match" in res.stdout
    summary = json.loads(next(tmp_path.glob("bus-start-15-rule-based/summary.json")).read_text())
    loop = row_figures(run_row(case("start-15", "average"), "rule-based"), 1e-3, 0.5)
    assert summary["stop_distance_m"] == pytest.approx(loop["stop_distance_m"], rel=1e-6)


@pytest.mark.parametrize(
    "args, match",
    [
        (["--scenarios", "dry,nowhere"], "--scenarios: unknown nowhere"),
        (["--bus", "dry"], "--bus: expected SCENARIO:FIRMWARE"),
        (["--firmwares", "nothing"], "'nothing' is not a firmware"),
    ],
)
def test_bench_control_names_a_bad_argument(tmp_path, absim, args, match):
    res = subprocess.run([absim, "bench", "control", "--out", str(tmp_path), *args], capture_output=True, text=True)
    assert res.returncode == 1
    assert res.stderr.startswith("absim bench: error:") and match in res.stderr


def test_a_written_block_replaces_what_stood_between_its_markers_and_nothing_else(tmp_path):
    from tools.doc_block import write_block

    markers = ("<!-- t: written by a test -->", "<!-- /t -->")
    doc = tmp_path / "doc.md"
    doc.write_text(f"# Title\n\nbefore\n{markers[0]}\nold\nlines\n{markers[1]}\nafter <!-- /t --> too\n")
    assert write_block(doc, markers, "| a |\n|---|\n\n")
    assert doc.read_text() == f"# Title\n\nbefore\n{markers[0]}\n| a |\n|---|\n{markers[1]}\nafter <!-- /t --> too\n"
    (tmp_path / "bare.md").write_text("no markers\n")
    assert not write_block(tmp_path / "bare.md", markers, "x") and (tmp_path / "bare.md").read_text() == "no markers\n"
