"""Scenario files: every shipped one loads; bad ones are refused with the file and key named."""

from __future__ import annotations

from pathlib import Path

import pytest

from dbc.base.errors import ConfigError
from dbc.base.scenario_file import load_scenario
from ecu.scenario import ecu_config
from vehicle_sim.scenario import sim_scenario

SHIPPED = sorted((Path(__file__).parents[1] / "tools" / "scenarios").glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_scenarios_load(path):
    doc, origin = load_scenario(path)
    sc = sim_scenario(doc, origin)
    cal, _ = ecu_config(doc, origin)
    assert sc.v0 > sc.v_stop and cal.controller.tick == sc.tick


def test_the_paper_scenario_is_the_default():
    doc, origin = load_scenario(SHIPPED[[p.name for p in SHIPPED].index("paper.toml")])
    assert sim_scenario(doc, origin) == sim_scenario({}, "default")
    assert ecu_config(doc, origin) == ecu_config({}, "default")


def test_values_reach_both_sides(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(
        'tick = 0.002\n[vehicle]\nv0 = 20\nkb = 0.9\nvariant = "average"\n[ecu.model]\nkb = 1.1\n'
        '[ecu.observer]\nk = 60\n[driver]\npressure = "0:0,0.1:3000"\n'
    )
    doc, origin = load_scenario(p)
    sc = sim_scenario(doc, origin)
    cal, _ = ecu_config(doc, origin)
    assert sc.v0 == 20.0 and sc.plant.vehicle.kb == 0.9 and sc.plant.variant == "average" and sc.tick == 0.002
    assert cal.model.kb == 1.1 and cal.observer.k == 60.0 and cal.controller.tick == 0.002
    assert sc.driver(0.05) == pytest.approx(1500.0)


@pytest.mark.parametrize(
    "text,match",
    [
        ("tick = ", "not valid TOML"),
        ("speed = 3", r"unknown key speed"),
        ("[vehicle]\nvv0 = 3", r"\[vehicle\]: unknown key vv0"),
        ("[vehicle]\nv0 = 'fast'", r"\[vehicle\]: v0 must be a number"),
        ("[vehicle]\nvariant = 'distributed'", "unknown LuGre variant"),
        ("[road]\ntheta = '0:1,x'", r"bad theta knot 'x'"),
        ("[road]\nmu = 1", r"\[road\]: unknown key mu"),
        ("[driver]\npressure = '0:-5'", "pressure must not be negative"),
        ("[end]\nv_stop = 40", r"v0 \(30.0 m/s\) must exceed \[end\] v_stop"),
        ("tick = 1.0", r"tick must be a number of seconds in \[0.0001, 0.1\]"),
        ("[ecu.observer]\ngain = 3", r"\[ecu.observer\]: unknown key gain"),
        ("[ecu.controller]\ntick = 0.002", r"\[ecu.controller\]: unknown key tick"),
        ("[ecu]\nfirmwar = 2", r"\[ecu\]: unknown key firmwar"),
        ("[ecu]\nfirmware = 2", r"\[ecu\] firmware: firmware must be a string"),
        ("ecu = 3", r"\[ecu\] must be a table"),
        ("[vehicle]\nm = -1", r"\[vehicle\]: m must be a positive number, got -1.0"),
        ("[vehicle]\nJ = 0", r"\[vehicle\]: J must be a positive number"),
        ("[vehicle]\nkappa = 'x'", r"kappa must be a non-negative number, got 'x'"),
        ("[vehicle]\nmu_s = 0.5", r"mu_s \(0.5\) must not be below mu_c"),
        ("[end]\nt_max = -1", r"t_max must be a positive number"),
        ("[ecu.model]\nkb = 0", r"\[ecu.model\]: kb must be a positive number"),
        ("[ecu.observer]\nmax_substep = 0", r"\[ecu.observer\]: max_substep must be a positive number"),
        ("[ecu.observer]\ngamma = 1", r"\[ecu.observer\]: gamma must be negative"),
        ("[ecu.controller]\npb_max = 0", r"pb_max must be a positive number"),
        ("[ecu.supervisor]\nv_min = -1", r"supervisor limits must not be negative"),
    ],
)
def test_bad_scenarios_name_the_file_and_key(tmp_path, text, match):
    p = tmp_path / "bad.toml"
    p.write_text(text + "\n")
    assert_refused(p, match)


def assert_refused(p: Path, match: str) -> None:
    """The scenario at ``p`` is refused with a ConfigError that matches ``match`` and names the file."""
    with pytest.raises(ConfigError, match=match) as info:
        doc, origin = load_scenario(p)
        sim_scenario(doc, origin)
        ecu_config(doc, origin)
    assert str(p) in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match=f"cannot read scenario {tmp_path}/nope.toml"):
        load_scenario(tmp_path / "nope.toml")


@pytest.mark.parametrize(
    "text,message",
    [
        ("[vehicle]\nvv0 = 3", "[vehicle]: unknown key vv0"),
        ("[vehicle]\nv0 = 200", ": v0 = 200.0 m/s turns the wheel faster than the DBC's 327.675 rad/s"),
        ("[driver]\npressure = '0:5e7'", ": [driver] pressure above the DBC's 40000000 Pa"),
    ],
)
def test_absim_run_refuses_a_bad_scenario_before_starting_anything(tmp_path, absim, text, message):
    import subprocess

    p = tmp_path / "bad.toml"
    p.write_text(text + "\n")
    res = subprocess.run([absim, "run", str(p), "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert res.returncode == 1
    assert res.stderr.strip() == f"absim run: error: {p}{message if message.startswith(':') else ' ' + message}"
    assert not (tmp_path / "out").exists()


def test_a_trace_cut_by_a_crash_reads_back_without_its_last_line(tmp_path):
    from dbc.node.runtime import Trace, read_trace

    tr = Trace(tmp_path / "t.csv", ["t", "v"])
    for k in range(10):
        tr.row([k * 1e-3, 30.0 - k])
    tr.close()
    (tmp_path / "t.csv").write_text((tmp_path / "t.csv").read_text() + "0.01,1.5e-")  # killed mid-write
    got = read_trace(tmp_path / "t.csv")
    assert got["v"].tolist() == [30.0 - k for k in range(10)]


@pytest.mark.parametrize(
    "raw,match",
    [
        ("tick = 0.001\n".encode("utf-16"), r"the scenario is UTF-16 text; TOML files are UTF-8"),
        ("tick = 0.001\n".encode("utf-32"), r"the scenario is UTF-32 text"),
        ("name = 'ok'\n# caf\xe9\n".encode("latin-1"), r"line 2, column 6: byte 0xE9 is not UTF-8"),
        (b"a = " + b"[" * 5000 + b"]" * 5000 + b"\n", r"nested too deep"),
        (b"[road]\ntheta = '0:inf'\n", r"\[road\] theta: theta knots must be finite numbers, got 0:inf"),
        (b"[road]\ntheta = 'nan:1'\n", r"\[road\] theta: theta knots must be finite"),
        (b"[driver]\npressure = '0:1000,inf:2000'\n", r"\[driver\] pressure: pressure knots must be finite"),
        (b"[road]\ntheta = 2.5\n", r"\[road\] theta: expected a string of time:value knots"),
        (b"[vehicle]\nv0 = inf\n", r"\[vehicle\]: v0 must be a finite number, got inf"),
        (b"[vehicle]\nm = nan\n", r"\[vehicle\]: m must be a finite number"),
        (b"[vehicle]\nkb = 1" + b"0" * 400 + b"\n", r"\[vehicle\]: kb must be a finite number"),
        (b"[ecu.supervisor]\nv_min = inf\n", r"\[ecu.supervisor\]: v_min must be a finite number"),
        (b"[ecu.observer]\ngamma = -inf\n", r"\[ecu.observer\]: gamma must be a finite number"),
        (b"name = 3\n", r"name must be a string"),
        # values that contradict others
        (
            b"[vehicle]\nkappa = 5.0\n",
            r"\[vehicle\]: kappa is the average-lumped plant's; it needs variant = \"average\"",
        ),
        (b"[ecu.observer]\ntheta_init = 7.0\n", r"theta_init \(7.0\) must be within \[theta_min, theta_max\]"),
        (
            b"[ecu.observer]\nmax_substep = 1e-300\n",
            r"\[ecu.observer\] max_substep = 1e-300 s makes 1e\+297 observer "
            r"substeps a tick",
        ),
        (b"tick = 0.01\n[end]\nt_max = 0.005\n", r"\[end\]: t_max must be at least one tick \(0.01 s\)"),
        (b"[end]\nt_max = 1e9\nv_stop = 0\n", r"\[end\]: t_max must be at least one tick .* and at most 3600 s"),
    ],
    ids=lambda v: v[:24].decode("latin-1") if isinstance(v, bytes) else None,
)
def test_bad_bytes_and_values_that_contradict_others_are_named(tmp_path, raw, match):
    """Encodings other than UTF-8, nan and inf anywhere, and keys that contradict each other: each a ConfigError
    naming the file (and the line and column, or the table and key), before anything runs."""
    p = tmp_path / "bad.toml"
    p.write_bytes(raw)
    assert_refused(p, match)


def test_a_utf8_byte_order_mark_is_read(tmp_path):
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf[vehicle]\nv0 = 20\n")
    doc, origin = load_scenario(p)
    assert sim_scenario(doc, origin).v0 == 20.0
