"""What ``absim run`` checks before anything starts (``plan_run``): its flags, the scenario, the firmware, the
faults, and the apps each node builds at start-up, built here first so that nothing starts that would fail."""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass

from dbc import secoc
from dbc.base.errors import AbsimError, ConfigError
from dbc.base.scenario_file import load_scenario
from dbc.codec import Codec, load_file
from dbc.messages import SECURED
from dbc.node.faults import BUS_KINDS, Fault, all_faults, check_for_run
from ecu.app import EcuApp, ecu_tick_row
from ecu.car_app import CarEcuApp, car_tick_row
from ecu.firmware import FirmwareKernel
from ecu.firmware4 import FirmwareKernel4
from ecu.interface import Firmware, Firmware4
from ecu.scenario import bus_firmware, bus_firmware4
from tools.loop.firmware_probe import check_firmware
from tools.run.budget import check_budget
from tools.run.canlog import check_log_name
from tools.run.folder import RUN_FILES
from vehicle_sim.app import SimApp
from vehicle_sim.scenario import SimScenario, sim_scenario


@dataclass(frozen=True)
class RunPlan:
    """A run checked whole: the scenario's simulator part, the ECU's firmware, the faults (the scenario's
    [[fault]] entries and --fault), the SecOC keys, and the apps built from them."""

    scenario: SimScenario
    firmware: Firmware | Firmware4  #: a car's is a four-wheel firmware
    faults: tuple[Fault, ...]
    keys: secoc.Keys
    sim: SimApp  #: compiled where this process runs it (--in-process), else interpreted
    ecu: EcuApp  #: likewise

    @property
    def bus_faults(self) -> bool:
        """Whether a fault acts on the bus or on a process: the injector node (``tools.run.injector``) joins."""
        return any(f.kind in BUS_KINDS for f in self.faults)


def plan_run(args: argparse.Namespace) -> RunPlan:
    """``absim run``'s arguments checked and the run's pieces built; ConfigError naming the flag, the file or the
    key before anything has started or been touched."""
    check_flags(args)
    doc, origin = load_scenario(args.scenario)
    sc = sim_scenario(doc, origin)
    if not args.no_limit:
        check_budget(sc.t_max, sc.tick, args.mode, origin)
    ecu = doc.get("ecu", {})
    spec = args.firmware if args.firmware is not None else ecu.get("firmware") if isinstance(ecu, dict) else None
    # a user's firmware in a process of its own first: one that crashes or never returns cannot take this one
    check_firmware(spec, args.scenario, "--firmware" if args.firmware is not None else f"{origin} [ecu] firmware")
    fw = (bus_firmware4 if sc.car is not None else bus_firmware)(doc, origin, args.firmware)  # a car: four wheels
    faults = tuple(all_faults(doc, origin, args.fault))
    check_for_run(faults, sc.tick)
    if args.in_process and any(f.kind in BUS_KINDS for f in faults):
        raise ConfigError(
            f"{next(f.where for f in faults if f.kind in BUS_KINDS)}: bus and process faults "
            "need the nodes as processes (not --in-process)"
        )
    keys = secoc.load_keys(args.key_file, SECURED) if args.key_file else secoc.Keys.generate(SECURED)
    sim, ecu = _apps(sc, fw, faults, keys, origin, args)
    return RunPlan(sc, fw, faults, keys, sim, ecu)


def check_flags(args: argparse.Namespace) -> None:
    """The flags that need no scenario: --log, --ecu-hang-at, and python-can's --timing (which the nodes'
    processes cannot be given)."""
    check_log_name(args.log)
    if args.log in RUN_FILES:
        raise ConfigError(f"--log {args.log!r}: the run writes a file of that name itself; name the CAN log otherwise")
    if args.ecu_hang_at is not None and not math.isfinite(args.ecu_hang_at):
        raise ConfigError(f"--ecu-hang-at {args.ecu_hang_at}: not a time")
    if "timing" in args:
        raise ConfigError("--timing cannot be passed on to the nodes' processes: put it in python-can's config file")


def _apps(
    sc: SimScenario,
    fw: Firmware | Firmware4,
    faults: tuple[Fault, ...],
    keys: secoc.Keys,
    origin: str,
    args: argparse.Namespace,
) -> tuple[SimApp, EcuApp]:
    """The simulator's and the ECU's apps as the nodes build them: interpreted first (a scenario the DBC cannot
    carry is refused before any compile); compiled only where this process runs them (--in-process) or must fill
    the on-disk cache, once, so that the nodes only load them."""
    car = sc.car is not None
    ecu_cached = FirmwareKernel4(fw).is_cached(car_tick_row) if car else FirmwareKernel(fw).is_cached(ecu_tick_row)
    compile_here = not args.interpreted and not (SimApp.is_cached(car) and ecu_cached)
    compiled = not args.interpreted and (args.in_process or compile_here)
    try:
        db = load_file()  # parsed once for both (each node has its own codec state)

        def apps(compiled: bool) -> tuple[SimApp, EcuApp]:
            return (
                SimApp(sc, Codec(db, tick_s=sc.tick, keys=keys), compiled=compiled, faults=faults),
                (CarEcuApp if car else EcuApp)(
                    fw, Codec(db, tick_s=fw.calibration.controller.tick, keys=keys), compiled=compiled
                ),
            )

        sim, ecu = apps(False)
        if compile_here:
            print(
                "absim run: compiling the tick (once for this version of absim; later runs load it from the cache)",
                file=sys.stderr,
                flush=True,
            )
        if compiled:
            sim, ecu = apps(True)
    except AbsimError as e:
        raise ConfigError(f"{origin}: {e}") from None
    return sim, ecu
