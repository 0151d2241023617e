"""``absim paper`` end to end, as a user runs it: the real command in a subprocess."""

import json
import math
import subprocess

import matplotlib.image as mpimg
import pytest

FIGURES = [
    "fig1_mu_slip.png",
    "fig2_mu_slip_theta.png",
    "fig3_optimal_slip.png",
    "fig4_plant_states.png",
    "fig5_brake_pressure.png",
    "fig6_observer_states.png",
    "fig7_estimation_errors.png",
    "fig8_ey.png",
]


@pytest.fixture(scope="module")
def paper_out(tmp_path_factory, absim):
    out = tmp_path_factory.mktemp("paper")
    # the default profile, spelt out with spaces: shows --theta is what the run uses
    theta = "0:1, 0.75:1, 1:4, 2.75:4, 3.5:2.5"
    res = subprocess.run(
        [absim, "paper", "--out", str(out), "--theta", theta], capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stderr
    return out, res.stdout


def test_writes_the_figures(paper_out):
    out, _ = paper_out
    for name in FIGURES:
        img = mpimg.imread(out / name)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300, name
        assert img.std() > 0.01, f"{name} is blank"


def test_paper_json(paper_out):
    out, stdout = paper_out
    res = json.loads((out / "paper.json").read_text())
    assert res["theta_profile"] == "0:1,0.75:1,1:4,2.75:4,3.5:2.5"
    assert res["gains"] == pytest.approx([0.3392, -2.5786, 46.4196], abs=5e-5)
    lmi = res["lmi"]
    assert lmi["paper_holds"] is False and lmi["synth_holds"] is True
    assert set(lmi["paper_worst_at"]) == {"s_hat", "ds_hat_dt"}
    assert res["slip_table"] == pytest.approx({"1": 0.3225, "2.5": 0.1695, "4": 0.1231}, abs=1e-3)
    fs, ob = res["full_state"], res["observer"]
    for m in (fs, ob):
        assert 0.5 < m["v_at_5s"] < 3.0  # "from 30 m/s to approximately 2 m/s over 5 seconds"
        assert 50 < m["stop_distance_m"] < 90
        assert m["pb_min"] >= 0 and m["pb_max"] < 5000  # figure 5: up to about 2500 Pa
        assert m["slip_rms_after_sliding"] < 0.05
    # eq 31 from sigma(0) = 30 s_hat(30, 1) with m1 = m2 = 5
    sigma0 = 30 * 0.2909
    assert fs["time_to_sliding_s"] == pytest.approx(math.log(1 + sigma0) / 5, abs=0.01)
    assert abs(ob["theta_hat_rel_error_at_5s"]) < 0.02
    assert -0.12 < ob["v_error_at_5s"] < 0  # figure 7: about -0.1 m/s, decaying slowly
    assert ob["ey_max_after_1s"] < 0.05  # figure 8
    study = res["optimal_slip_study"]
    assert set(study) == {"lumped", "average"}
    for plant in study.values():
        for road in ("1", "2.5", "4"):
            row = plant["roads"][road]
            assert row["stop_distance_best_m"] <= row["stop_distance_table_m"] * (1 + 1e-6)
    assert "gains g1 g2 g3 = 0.3392 -2.5786 46.4196" in stdout


def test_lumped_plant_prefers_tiny_slip_and_average_lumped_an_interior_one(paper_out):
    """The best constant slip on theta = 1 (``tools.paper.slip_study.best_constant_slip``, in paper.json's study)
    against the table's: monotone steady state on the lumped plant, an interior optimum on the average-lumped one."""
    out, _ = paper_out
    study = json.loads((out / "paper.json").read_text())["optimal_slip_study"]
    lumped, average = study["lumped"]["roads"]["1"], study["average"]["roads"]["1"]
    assert lumped["best_constant_slip"] < 0.02  # monotone steady state: less slip is always better
    assert lumped["stop_distance_best_m"] < 0.9 * lumped["stop_distance_table_m"]
    assert 0.1 < average["best_constant_slip"] < 0.8
    assert average["stop_distance_best_m"] <= average["stop_distance_table_m"]


def test_bad_theta_option_is_one_line(tmp_path, absim):
    res = subprocess.run(
        [absim, "paper", "--out", str(tmp_path), "--theta", "0:1,1:1:2"], capture_output=True, text=True
    )
    assert res.returncode == 1
    assert (
        res.stderr.strip()
        == "absim paper: error: bad theta knot '1:1:2' in '0:1,1:1:2': expected time:theta, e.g. 2.25:4"
    )
    assert not (tmp_path / "paper.json").exists()
