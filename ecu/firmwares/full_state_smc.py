"""The paper's sliding-mode controller on the plant's true states and road condition (section 3).

Source: Patel, Edwards & Spurgeon, IJSS 38(11), 2007, section 3 (eqs 13, 27-31; figures 4-5). It reads the
plant's true z, v, x3 and theta, which no frame carries: it runs in the closed loop (``absim bench control``,
``absim paper``), not on a bus.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dbc.base.slip import longitudinal_slip
from ecu.controller import control_law, control_params
from ecu.interface import I_DTHETA, I_THETA, I_V, I_X3, I_Z, Firmware
from ecu.observer import ObserverDesign, model_rates
from ecu.slip_table import SlipTable, slip_lookup

SIGNALS = ("z_hat", "v_hat", "x3_hat", "theta_hat", "s_hat", "slip_hat", "sigma")
G_Z, G_V, G_X3, G_THETA, G_S_HAT, G_SLIP_HAT, G_SIGMA = range(len(SIGNALS))


def full_state_step(st, inp, p, out) -> float:
    """Eq 30 on the true state, the table's slip at the true v and theta and its derivative (eq 28) from the
    model's v' and the road's dtheta/dt."""
    p_model, p_ctl, v_grid, theta_grid, padded, constant = p[0], p[1], p[2], p[3], p[4], p[5][0]
    x0, x1, x2, th = inp[I_Z], inp[I_V], inp[I_X3], inp[I_THETA]
    if constant > 0.0:
        tgt, ds_dt = constant, 0.0
    else:
        tgt, ds_dv, ds_dth = slip_lookup(x1, th, v_grid, theta_grid, padded)
        dv = model_rates(x0, x1, x2, 0.0, th, p_model)[1]  # v' does not depend on Pb (eq 10)
        ds_dt = ds_dv * dv + ds_dth * inp[I_DTHETA]
    pb, _, sig = control_law(x0, x1, x2, th, tgt, ds_dt, p_ctl)
    out[G_Z], out[G_V], out[G_X3], out[G_THETA] = x0, x1, x2, th
    out[G_S_HAT], out[G_SLIP_HAT], out[G_SIGMA] = tgt, longitudinal_slip(x1, x2, 0.0), sig
    return pb


@dataclass(frozen=True)
class FullStateTuning:
    #: a constant target slip instead of the table's (0: the table); the oracle of ``tools.loop.limits`` searches it
    constant_slip: float = 0.0


class FullStateSmc(Firmware):
    """The paper's SMC with true states and theta (section 3): the reference its observer loop is judged by."""

    SIGNALS = SIGNALS
    V_REF = "v_hat"
    TRUTH = True
    Tuning = FullStateTuning
    step = staticmethod(full_state_step)

    def params(self) -> tuple:
        c, t = self.calibration, SlipTable.load()
        return (
            ObserverDesign(c.model, c.observer).p,
            control_params(c.model, c.controller),
            t.v,
            t.theta,
            t.padded,
            np.array([self.tuning.constant_slip]),
        )
