"""absim campaign on the two-track car: its runs in the car's compiled loop with the car's figures by name, on a
real local Dask cluster (TLS, on 127.0.0.1) and serially, one table."""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq

from dbc.base.scenario_file import load_scenario
from tools.campaign.driver import run_campaign
from tools.campaign.runs import CAR_METRICS, METRICS
from tools.campaign.spec import load_spec, scenario_doc
from tools.campaign.table import read_table
from tools.engine.cluster import EngineOptions
from tools.scoreboard.car_board import car_case_of, car_row

SPEC = """
[campaign]
scenario = "split-mu-50"
firmwares = ["rule-based"]
[grid]
"vehicle.v0" = [8.0, 10.0]
"""


def test_a_car_campaign_on_a_dask_cluster_gives_the_serial_table_with_the_cars_figures(tmp_path):
    spec_path = tmp_path / "car.toml"
    spec_path.write_text(SPEC)
    spec = load_spec(spec_path)
    summary = run_campaign(spec, tmp_path / "local", EngineOptions(workers=1))
    assert summary["workers"] == 1 and summary["failed"] == 0
    run_campaign(spec, tmp_path / "serial", EngineOptions(serial=True))
    tables = {k: pq.read_table(tmp_path / k / "runs.parquet") for k in ("local", "serial")}
    assert tables["local"].equals(tables["serial"])
    rows = read_table(tmp_path / "serial").to_pylist()
    names = tables["serial"].column_names
    assert (
        all(m in names for m in CAR_METRICS) and "oracle_slip" not in names
    )  # the car's figures, not the quarter car's
    assert set(CAR_METRICS) - set(METRICS) and "lock_time_fl_s" in names
    assert [r["vehicle.v0"] for r in rows] == [8.0, 10.0]
    for r in rows:
        assert r["status"] == "ok" and r["ratio_to_limit"] == r["stop_distance_m"] / r["limit_distance_m"]
        assert r["steering_max_deg"] > 0.0  # split-mu: the driver steers against the yaw
    # the faster stop is the longer one, and a row is the car's scoreboard's row for that point
    assert rows[0]["stop_distance_m"] < rows[1]["stop_distance_m"]
    run = spec.runs()[1]
    base, origin = load_scenario(Path(run.scenario_path))
    same = car_row(car_case_of(run.scenario, scenario_doc(run, base), origin), "rule-based")
    assert rows[1]["stop_distance_m"] == same["stop_distance_m"]
