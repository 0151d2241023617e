"""The fault memory's monitors: from what the ECU knows after a tick (its codec's receive state, its fault word,
the newest wheel speeds), each DTC's result for one sample (``dtc.report``: failed, passed, not tested), the
live values (``dids.LIVE``'s keys) and the self-test's checks. Sampled every ``EVERY`` ticks, in the tick's
thread at its end (``ecu.diag.service``), so that the samples are in simulated time.

What each monitor tests:

* ``wheel_<w>_missing``: the frame that carries the wheel (WheelSpeedFront for FL and FR, WheelSpeedRear for
  RL and RR) is not valid (timed out); tested once the frame has been valid, and while its peer (``_PEERS``: the
  other wheel frame, of the same cycle) is: a network gone silent (the simulator stopped at the end of a run, or
  killed) is no sensor's fault. The peer has a timeout as short as the frame's own, or shorter, so that silence
  never looks like one frame missing: DriverBrakeDemand, 10 times the wheels' cycle, outlived them by 45 ms at
  every run's end, long enough to confirm all four wheels missing.
* ``wheel_fl_implausible``: the supervisor's WHEEL_SPEED_IMPLAUSIBLE (FL against FR, ``ecu.plausibility``); the
  other wheels: more than ``IMPLAUSIBLE_REL`` off the median of the other three, tested above ``MOVING`` and only
  while the ABS controls no wheel (nor did within the plausibility checks' hold): in ABS control the wheels differ
  for real (on split-mu the icy wheels run 10-100 % below the dry ones), as a real ECU's sensor monitoring, which
  compares the wheels in unbraked and lightly braked driving, suspends it (docs/decisions.md, "Diagnostics on the
  car"). A sensor that fails during a stop is caught once the stop's ABS control has ended.
* ``wheel_<w>_stuck``: the wheel's value has not changed for ``STUCK_S`` while the median of the other wheels
  moved more than ``STUCK_MOVE`` since it last changed (and stays stuck while it does not change, even once the
  others have stopped: a sensor frozen at speed on a car that stands still).
* ``driver_missing``: DriverBrakeDemand not valid (tested as the wheels' missing frames are, while a wheel frame
  is valid).
* ``auth_failures``: the codec's authentication alarm (``dbc.codec.Codec.auth_event``).
* ``tick_overrun``: a tick since the last sample started a whole period or more late (real time only), tested
  while WheelSpeedFront, the frame that releases the tick, is valid: without it the ticks are the watchdog's,
  which no frame waits for (a run's end, when its teardown takes the host's cores, is no overrun).
"""

from __future__ import annotations

import math
from statistics import median

from dbc.messages import FaultFlag

EVERY = 10  #: ticks between samples
MOVING = 5.0  #: [rad/s] the median wheel speed above which the wheels are compared
IMPLAUSIBLE_REL = 0.3  #: a wheel this far (relative) off the others' median is implausible
STUCK_S = 0.1  #: [s] unchanged this long ...
STUCK_MOVE = 1.0  #: [rad/s] ... while the others moved this much: stuck
WHEELS = ("fl", "fr", "rl", "rr")
_FRAME = {"fl": "WheelSpeedFront", "fr": "WheelSpeedFront", "rl": "WheelSpeedRear", "rr": "WheelSpeedRear"}
_SIGNAL = {w: f"WheelSpeed{w.upper()}" for w in WHEELS}
_IMPLAUSIBLE = int(FaultFlag.WHEEL_SPEED_IMPLAUSIBLE)
#: a frame's missing is tested while one of its peers is valid; a peer's timeout is as short as the frame's, or
#: shorter (the wheels' cycle is 1 ms, the driver's demand's 10 ms)
_PEERS = {
    "WheelSpeedFront": ("WheelSpeedRear",),
    "WheelSpeedRear": ("WheelSpeedFront",),
    "DriverBrakeDemand": ("WheelSpeedFront", "WheelSpeedRear"),
}


class Monitor:
    """The monitors' memory between samples: which frames have been valid, each wheel's last change."""

    def __init__(self) -> None:
        self.seen: set[str] = set()
        #: per wheel: (its value, since when [s], the others' median then)
        self.last: dict[str, tuple[float, float, float]] = {}

    def sample(
        self,
        valid: dict[str, bool],
        wheels: dict[str, float],
        faults: int,
        auth: bool,
        overrun,
        t_s: float,
        in_control: bool = False,
    ):
        """Each DTC's result (``dtc.SPECS``' names) from one sample at t_s [s]: ``valid``, each message's
        validity; ``wheels``, the newest speed of each wheel [rad/s] (NaN: none yet); ``faults``, the tick's
        FaultFlag bits; ``auth``, the authentication alarm; ``overrun``, whether a tick overran (None: no deadline
        to overrun, lockstep); ``in_control``, whether the ABS controls a wheel (no wheel-against-median test)."""
        self.seen |= {m for m, ok in valid.items() if ok}
        out: dict[str, bool | None] = {}
        for w in WHEELS:
            frame = _FRAME[w]
            present = valid[frame]
            out[f"wheel_{w}_missing"] = self._missing(frame, valid)
            others = [wheels[o] for o in WHEELS if o != w and math.isfinite(wheels[o])]
            ref = median(others) if others else math.nan
            v = wheels[w]
            moving = present and math.isfinite(v) and ref > MOVING and not in_control
            if w == "fl":
                out["wheel_fl_implausible"] = bool(faults & _IMPLAUSIBLE) if present else None
            else:
                out[f"wheel_{w}_implausible"] = abs(v - ref) > IMPLAUSIBLE_REL * ref if moving else None
            tested = present and math.isfinite(v) and math.isfinite(ref)
            out[f"wheel_{w}_stuck"] = self._stuck(w, v, ref, t_s) if tested else None
        out["driver_missing"] = self._missing("DriverBrakeDemand", valid)
        out["auth_failures"] = bool(auth)
        out["tick_overrun"] = overrun if valid["WheelSpeedFront"] else None
        return out

    def _missing(self, frame: str, valid: dict[str, bool]) -> bool | None:
        """Whether ``frame`` is missing; None (not tested) before it came, or while its peers are silent too."""
        up = any(valid[p] for p in _PEERS[frame])
        return (not valid[frame]) if frame in self.seen and up else None

    def _stuck(self, w: str, v: float, ref: float, t_s: float) -> bool:
        last = self.last.get(w)
        if last is None or last[0] != v:
            self.last[w] = (v, t_s, ref)
            return False
        _, since, ref_then = last
        return t_s - since >= STUCK_S and abs(ref - ref_then) > STUCK_MOVE


def wheel_speeds(signals: dict[str, dict]) -> dict[str, float]:
    """Each wheel's newest speed [rad/s] from the newest decoded signals of each message (NaN: none yet)."""
    return {w: float(signals.get(_FRAME[w], {}).get(_SIGNAL[w], math.nan)) for w in WHEELS}


def live_signals(record) -> dict[str, float]:
    """The live values the firmware gives (``dids.LIVE``: v_hat, theta_hat, slip, pb_cmd) from the ECU's last tick
    record (``EcuApp.last``; None: no tick yet, all NaN). A quarter car's record has them by their names; a car's
    has its vehicle layer's speed reference (v_hat) and each wheel's signals and command by ``<name>_<wheel>``, of
    which the DIDs, one value each, read the front left wheel's (the wheel ``wheel_fl_implausible`` names)."""
    sig = {} if record is None else record._asdict()
    car = "v_ref" in sig

    def get(name: str) -> float:
        return float(sig.get(f"{name}_fl" if car else name, math.nan))

    return {
        "v_hat": float(sig["v_ref"]) if car else get("v_hat"),
        "theta_hat": get("theta_hat"),
        "slip": get("slip_hat"),
        "pb_cmd": get("pb_cmd"),
    }
