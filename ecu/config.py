"""The ECU's part of a scenario file: calibration ([ecu.model], [ecu.observer], [ecu.controller]) and the
supervisor's limits ([ecu.supervisor]); the top-level ``tick`` is the ECU tick.

    [ecu.model]       kb = 0.85 ...   the firmware's own model: set it wrong to test a mis-calibrated ECU
    [ecu.observer]    k = 50.0, gamma = -1.0, theta_init = 2.5 ...
    [ecu.controller]  m1 = 10.0, m2 = 10.0, pb_max = 2e7 ...
    [ecu.supervisor]  driver_threshold = 50.0, v_min = 0.3
"""

from __future__ import annotations

from typing import Any

from dbc.config import build, table, tick_of
from dbc.errors import ConfigError
from ecu.calibration import Calibration, ControllerCalibration, ModelCalibration, ObserverCalibration
from ecu.supervisor import SupervisorLimits


def ecu_config(doc: dict[str, Any], origin: str) -> tuple[Calibration, SupervisorLimits]:
    """Calibration and supervisor limits from a loaded scenario (``dbc.config.load_scenario``)."""
    ecu = table(doc, "ecu", origin)
    if extra := set(ecu) - {"model", "observer", "controller", "supervisor"}:
        raise ConfigError(f"{origin} [ecu]: unknown key {', '.join(sorted(extra))}")
    where = lambda t: f"{origin} [ecu.{t}]"  # noqa: E731
    model = build(ModelCalibration, table(ecu, "model", origin), where("model"))
    observer = build(ObserverCalibration, table(ecu, "observer", origin), where("observer"))
    controller = build(ControllerCalibration, table(ecu, "controller", origin), where("controller"), tick=tick_of(doc, origin))
    limits = build(SupervisorLimits, table(ecu, "supervisor", origin), where("supervisor"))
    try:
        cal = Calibration(model=model, observer=observer, controller=controller)
    except ConfigError as e:
        raise ConfigError(f"{origin}: {e}") from None
    return cal, limits
