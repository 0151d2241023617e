"""Architecture: the firmware never imports the world, and its maths imports no I/O."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MATHS = ["calibration", "model", "slip_table", "observer", "controller", "firmware", "supervisor", "interface",
         "actuator_model", *(f"firmwares/{p.stem}" for p in sorted((ROOT / "ecu" / "firmwares").glob("*.py")))]


def imported_modules(path: Path) -> set[str]:
    mods = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            mods |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            mods.add(node.module.split(".")[0])
    return mods


@pytest.mark.parametrize("path", sorted((ROOT / "ecu").rglob("*.py")), ids=lambda p: p.name)
def test_ecu_never_imports_vehicle_sim(path):
    assert "vehicle_sim" not in imported_modules(path)


@pytest.mark.parametrize("name", MATHS)
def test_firmware_maths_imports_no_io(name):
    assert not imported_modules(ROOT / "ecu" / f"{name}.py") & {"can", "rerun", "vehicle_sim", "tools"}


def test_loading_the_firmware_loads_no_world_and_no_bus():
    code = (
        "import sys, ecu.firmwares.observer_smc as f; f.ObserverSmc(); "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('vehicle_sim', 'can', 'rerun', 'tools')]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stdout + res.stderr
