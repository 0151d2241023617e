"""Start-up: ``absim --help`` imports no subcommand, a node process imports only what a node needs.

Each case runs in a fresh interpreter and the test reads the modules it ended with (``sys.modules``, at
exit), never a time: machines are noisy, a module list is not. benchmarks/bench_startup.py has the times.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import types
from importlib.util import find_spec
from pathlib import Path

import pytest

from dbc.base.errors import ConfigError
from dbc.node.lean import needs_mf4
from tools.cli import main as cli

ROOT = Path(__file__).resolve().parents[1]

#: Never in a node process (the simulator, the ECU, the logger) nor in ``absim --help``. numba, which a
#: node may import for its compiled tick, imports the top of scipy (a version check) and scipy.linalg (BLAS
#: for np.dot) but never scipy.integrate: that one comes only from the offline tools.
NODE_FORBIDDEN = ("matplotlib", "scipy.integrate", "pandas", "asammdf")
#: Nor these in ``absim --help``, which imports no subcommand's module.
HELP_FORBIDDEN = (*NODE_FORBIDDEN, "numpy", "scipy", "can", "cantools", "rerun", "pyarrow", "numba", "cvxpy")

#: Prefixed to each case's code: at exit (after --help's SystemExit too) write the modules loaded to argv[1].
PROBE = """\
import atexit, json, runpy, sys
_out = sys.argv.pop(1)
atexit.register(lambda: json.dump([m for m, v in list(sys.modules.items()) if v is not None], open(_out, "w")))
"""


def modules_after(code: str, tmp_path: Path, returncode: int = 0) -> set[str]:
    """The modules a fresh interpreter (in the checkout, like CI's) has loaded once ``code`` has run."""
    out = tmp_path / "modules.json"
    res = subprocess.run(
        [sys.executable, "-c", PROBE + code, str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "RERUN_ANALYTICS": "0", "MPLBACKEND": "Agg"},
    )
    assert res.returncode == returncode, res.stderr[-2000:]
    return set(json.loads(out.read_text()))


def loaded(modules: set[str], names: tuple[str, ...]) -> list[str]:
    """Which of ``names`` (packages: a submodule counts for its package) are among ``modules``."""
    return [n for n in names if any(m == n or m.startswith(n + ".") for m in modules)]


def absim(*argv: str) -> str:
    """Code that runs ``absim ARGV`` as the console script does."""
    return f"from tools.cli.main import main\nsys.exit(main({list(argv)!r}))\n"


def module_main(module: str, *argv: str) -> str:
    """Code that runs ``python -m MODULE ARGV``."""
    return (
        f"sys.argv = [{module!r}, *{list(argv)!r}]\nrunpy.run_module({module!r}, run_name='__main__', alter_sys=True)\n"
    )


def node_import(module: str) -> str:
    """Code that imports a node's module as its process does: dbc.node.lean first, as every entry point."""
    return f"import dbc.node.lean\ndbc.node.lean.node_process([])\nimport {module}\n"


def test_top_level_help_imports_no_subcommand(tmp_path):
    mods = modules_after(absim("--help"), tmp_path)
    assert not loaded(mods, HELP_FORBIDDEN)
    assert not {m for _, m, _ in cli.COMMANDS} & mods, "a subcommand's module"


def test_an_unknown_command_imports_no_subcommand(tmp_path):
    mods = modules_after(absim("nosuch"), tmp_path, returncode=2)
    assert not loaded(mods, HELP_FORBIDDEN)


@pytest.mark.parametrize(
    "case",
    [
        absim("ecu", "--help"),
        absim("sim", "--help"),
        module_main("ecu", "--help"),
        module_main("vehicle_sim", "--help"),
        module_main("tools.run.canlog", "--help"),
        node_import("ecu.node"),
        node_import("vehicle_sim.node"),
        "import tools.run.canlog\n",
    ],
    ids=[
        "absim ecu --help",
        "absim sim --help",
        "python -m ecu --help",
        "python -m vehicle_sim --help",
        "python -m tools.run.canlog --help",
        "import ecu.node",
        "import vehicle_sim.node",
        "import tools.run.canlog",
    ],
)
def test_a_node_imports_only_what_a_node_needs(case, tmp_path):
    mods = modules_after(case, tmp_path)
    assert not loaded(mods, NODE_FORBIDDEN)


@pytest.mark.skipif(find_spec("asammdf") is None, reason="asammdf is not installed (python-can's mf4 extra)")
def test_the_logger_keeps_asammdf_for_a_mf4_log(tmp_path):
    mods = modules_after(module_main("tools.run.canlog", "--log", str(tmp_path / "run.MF4"), "--help"), tmp_path)
    assert "asammdf" in mods and "can.io.mf4" in mods


def test_a_lean_process_logs_to_rerun_without_pandas(tmp_path):
    """pyarrow asks for pandas on its first array of a Python list, which every archetype logged from Python makes:
    in a lean process (a node's recorder, ``absim run``) it hears "not installed", and the event is logged all the
    same (a failed conversion would be a RerunWarning, here an error)."""
    code = node_import("rerun") + (
        "import warnings\nwarnings.simplefilter('error')\nimport pyarrow as pa\n"
        "assert pa.array(['x']).to_pylist() == ['x']\nrerun.TextLog('an event', level='WARN')\n"
    )
    assert not loaded(modules_after(code, tmp_path), ("pandas", "asammdf"))


def test_a_replay_of_a_named_log_without_a_recording_imports_no_rerun_pandas_or_asammdf(tmp_path):
    from tests.support.synthetic import drive_frames, write_log

    log, out = tmp_path / "drive.log", tmp_path / "out"
    write_log(str(log), drive_frames(300))
    mods = modules_after(absim("replay", str(log), "--out", str(out), "--no-rerun", "--quiet"), tmp_path)
    assert not loaded(mods, ("rerun", "pandas", "asammdf", "matplotlib"))
    assert (out / "estimates.parquet").stat().st_size > 0 and not (out / "replay.rrd").exists()
    # a folder of logs may hold a .mf4: a replay of one keeps asammdf (a .mf4 named: dbc.node.lean's own check)
    assert cli.lean("replay", [str(log), "--out", str(out)]) and not cli.lean("replay", [str(tmp_path)])


def test_needs_mf4():
    assert needs_mf4(["--log", "a/run.mf4"]) and needs_mf4(["--log=RUN.MF4"]) and needs_mf4(["--lo", "x.mf4"])
    assert not needs_mf4(["--log", "run.log"]) and not needs_mf4([]) and not needs_mf4(["mf4"])


def test_the_table_is_what_the_modules_register():
    """Each row's help is its module's; a module registers exactly its rows' names, in the table's order."""
    rows = [(name, help_) for name, _, help_ in cli.COMMANDS]
    for module in dict.fromkeys(m for _, m, _ in cli.COMMANDS):
        first = next(name for name, m, _ in cli.COMMANDS if m == module)
        sub = cli.build_parser(first)._subparsers._group_actions[0]
        assert [(a.dest, a.help) for a in sub._choices_actions] == rows
        for name, m, _ in cli.COMMANDS:  # the module's own parsers (with a handler), the others placeholders
            assert (sub.choices[name].get_default("handler") is not None) == (m == module), name


def test_the_command_in_argv():
    assert cli.command_in(["--debug", "run", "x"]) == "run"
    assert cli.command_in(["-h"]) is None and cli.command_in([]) is None
    assert cli.command_in(["--", "--odd"]) == "--odd"


@pytest.fixture
def fake_command(monkeypatch):
    """``absim fake`` from a module that is not on disk: its handler raises what the test sets."""
    raised: list[BaseException] = []

    def handler(args: argparse.Namespace) -> int:
        raise raised[0]

    def add_subparser(sub) -> None:
        sub.add_parser("fake", help="a fake").set_defaults(handler=handler)

    module = types.ModuleType("absim_fake_command")
    module.add_subparser = add_subparser
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setattr(cli, "COMMANDS", (*cli.COMMANDS, ("fake", module.__name__, "a fake")))
    return raised


def test_errors_stay_one_line(fake_command, capsys):
    fake_command.append(ConfigError("bad value"))
    assert cli.main(["fake"]) == 1
    assert capsys.readouterr().err == "absim fake: error: bad value\n"
    fake_command[0] = FileNotFoundError(2, "No such file", "x.toml")
    assert cli.main(["fake"]) == 1
    assert capsys.readouterr().err.startswith("absim fake: error: [Errno 2]")
    assert cli.main(["--debug", "fake"]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_ctrl_c_is_exit_130(fake_command, capsys):
    fake_command.append(KeyboardInterrupt())
    assert cli.main(["fake"]) == 130
    assert capsys.readouterr().err == "absim fake: interrupted\n"


def test_usage_errors_are_argparses(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["nosuch"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "invalid choice: 'nosuch'" in err and "'slip-table'" in err
    with pytest.raises(SystemExit) as e:
        cli.main([])
    assert e.value.code == 2 and "required: COMMAND" in capsys.readouterr().err
