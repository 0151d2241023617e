"""Physical parameters of the simulated world (tables A1 and A2 of the paper)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from dbc.base.errors import ConfigError
from dbc.base.scenario_file import check_ranges

#: The plant variants: the paper's lumped LuGre (eq 3) or Canudas-de-Wit's average-lumped one.
LuGreVariant = Literal["lumped", "average"]


@dataclass(frozen=True)
class TyreParams:
    """LuGre friction parameters, table A1."""

    vs: float = 6.57  #: Stribeck relative velocity [m/s]
    L: float = 0.20  #: contact patch length [m] (used by the pseudo-static curve and kappa)
    sigma0: float = 181.54  #: bristle stiffness [1/m]
    sigma1: float = 0.70  #: bristle damping [s/m]
    sigma2: float = 0.0018  #: viscous relative damping [s/m]
    mu_c: float = 0.8  #: normalised Coulomb friction [-]
    mu_s: float = 1.55  #: normalised static friction [-]
    alpha: float = 0.5  #: exponent of the Stribeck curve, eq 7 [-]

    def __post_init__(self) -> None:
        check_ranges(self, positive=("vs", "L", "sigma0", "sigma1", "mu_c", "mu_s", "alpha"), nonnegative=("sigma2",))
        if self.mu_s < self.mu_c:
            raise ConfigError(f"mu_s ({self.mu_s}) must not be below mu_c ({self.mu_c})")


@dataclass(frozen=True)
class VehicleParams:
    """Quarter-car parameters, table A2, plus the two values the paper does not print."""

    r: float = 0.323  #: effective rolling radius [m]
    J: float = 2.603  #: wheel inertia [kg m^2]
    m: float = 1701.0  #: vehicle mass [kg]
    sigma_v: float = 0.005  #: rolling resistance, F_av = sigma_v m g v [s/m]
    sigma_w: float = 1.0  #: viscous rotational friction [N m s/rad]
    g: float = 9.81  #: gravity [m/s^2]; not printed, reproduces the published observer gains
    kb: float = 0.85  #: brake gain [N m/Pa]; lost from the text, backed out of figure 5

    def __post_init__(self) -> None:
        check_ranges(self, positive=("r", "J", "m", "g", "kb"), nonnegative=("sigma_v", "sigma_w"))

    @property
    def Fn(self) -> float:
        """Normal load on one wheel, m g / 4 [N] (flat road, load shared equally)."""
        return self.m * self.g / 4.0

    @property
    def q(self) -> float:
        """The aggregate parameter of eq 12, g + Fn r^2 / J [m/s^2]."""
        return self.g + self.Fn * self.r**2 / self.J


@dataclass(frozen=True)
class PlantParams:
    """Everything the plant integrates with."""

    tyre: TyreParams = TyreParams()
    vehicle: VehicleParams = VehicleParams()
    variant: LuGreVariant = "lumped"
    #: kappa of the average-lumped variant [1/m]. 2/L gives the average-lumped steady state the
    #: same small-slip stiffness (d mu/d s at s = 0, sigma0 L / 2) as the distributed model whose
    #: pseudo-static curve is eq 8.40; see ``tyre.average_lumped_kappa``.
    kappa: float | None = None

    def __post_init__(self) -> None:
        if self.variant not in ("lumped", "average"):
            raise ConfigError(f"unknown LuGre variant {self.variant!r}: use 'lumped' or 'average'")
        if self.kappa is not None:
            check_ranges(self, nonnegative=("kappa",))

    @property
    def kappa_eff(self) -> float:
        """The kappa the plant uses [1/m]: 0 for the lumped plant."""
        if self.variant == "lumped":
            return 0.0
        return self.kappa if self.kappa is not None else 2.0 / self.tyre.L
