"""NLESOPPFTC: the paper's controller, NLESO + PPC + fast non-singular terminal sliding mode.

Two named configurations:

- ``paper``: the gains of Section 4 as printed (alpha, h of fal are not given: 0.5, 0.01).
- ``tuned``: what works under the paper's own input limits (see docs/reproduction.md): a z funnel
  that a 16 N thrust limit can follow, faster position surfaces, a gentler yaw funnel.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from quadftc.common.airframe import Airframe
from quadftc.control.cascade import CascadeController, Safeguards
from quadftc.control.funnel import Funnel
from quadftc.control.observer import NLESO
from quadftc.control.registry import Configurable
from quadftc.control.sliding import TerminalPPCLaw

CHANNELS = ("x", "y", "z", "phi", "theta", "psi")


@dataclass(frozen=True)
class TerminalChannel:
    """Gains of one channel: surface b, c (1/s); reaching k1 (1/s), k2; funnel rho0, rho_inf, l."""

    b: float
    c: float
    k1: float
    k2: float
    rho0: float
    rho_inf: float
    rate: float
    m_factor: float = 1.0


@dataclass(frozen=True)
class NLESOPPFTCConfig:
    """All gains of the paper's controller; exponent n/m shared by every surface."""

    x: TerminalChannel
    y: TerminalChannel
    z: TerminalChannel
    phi: TerminalChannel
    theta: TerminalChannel
    psi: TerminalChannel
    n: int = 23
    m: int = 25
    beta_position: tuple[float, float] = (40.0, 4000.0)  #: beta_X1 (1/s), beta_X2 (1/s^2)
    beta_attitude: tuple[float, float] = (60.0, 3600.0)  #: beta_Theta1, beta_Theta2
    fal_alpha: float = 0.5
    fal_h: float = 0.01
    init_fill: float | None = 0.9  #: funnel initialisation rule (quadftc.control.funnel)
    eps_floor: float = 1e-6  #: regularisation of |eps|^(n/m - 1)
    observers: bool = True  #: False runs PPC-NFTSMC without NLESO (ablation)
    safeguards: Safeguards = field(default_factory=Safeguards)


PAPER = NLESOPPFTCConfig(
    x=TerminalChannel(b=0.1, c=0.1, k1=120.0, k2=50.0, rho0=2.0, rho_inf=0.01, rate=0.8),
    y=TerminalChannel(b=0.1, c=0.1, k1=100.0, k2=1.0, rho0=1.0, rho_inf=0.01, rate=0.9),
    z=TerminalChannel(b=0.1, c=1.0, k1=200.0, k2=100.0, rho0=8.0, rho_inf=0.1, rate=0.9),
    phi=TerminalChannel(b=55.0, c=15.0, k1=55.0, k2=5.0, rho0=1.0, rho_inf=0.1, rate=1.0),
    theta=TerminalChannel(b=55.0, c=15.0, k1=55.0, k2=5.0, rho0=1.0, rho_inf=0.1, rate=1.0),
    psi=TerminalChannel(b=55.0, c=15.0, k1=55.0, k2=15.0, rho0=1.0, rho_inf=0.01, rate=1.0),
)

TUNED = replace(
    PAPER,
    x=TerminalChannel(b=1.5, c=0.5, k1=3.0, k2=1.0, rho0=2.0, rho_inf=0.05, rate=0.8),
    y=TerminalChannel(b=1.5, c=0.5, k1=3.0, k2=1.0, rho0=1.0, rho_inf=0.05, rate=0.9),
    z=TerminalChannel(b=1.5, c=0.5, k1=3.0, k2=1.0, rho0=8.0, rho_inf=0.1, rate=0.5),
    phi=TerminalChannel(b=20.0, c=5.0, k1=20.0, k2=5.0, rho0=1.0, rho_inf=0.1, rate=1.0),
    theta=TerminalChannel(b=20.0, c=5.0, k1=20.0, k2=5.0, rho0=1.0, rho_inf=0.1, rate=1.0),
    psi=TerminalChannel(b=20.0, c=5.0, k1=20.0, k2=5.0, rho0=1.0, rho_inf=0.05, rate=1.0),
    beta_attitude=(180.0, 32400.0),
)

CONFIGS = {"paper": PAPER, "tuned": TUNED}


def build(airframe: Airframe, config: NLESOPPFTCConfig = TUNED, informed: bool = True) -> CascadeController:
    """A CascadeController running the paper's laws and observers with ``config``."""
    laws, observers = [], []
    for i, name in enumerate(CHANNELS):
        ch: TerminalChannel = getattr(config, name)
        funnel = Funnel(ch.rho0, ch.rho_inf, ch.rate, ch.m_factor, init_fill=config.init_fill)
        laws.append(TerminalPPCLaw(funnel, ch.b, ch.c, config.n, config.m, ch.k1, ch.k2, config.eps_floor))
        beta1, beta2 = config.beta_position if i < 3 else config.beta_attitude
        observers.append(NLESO(beta1, beta2, config.fal_alpha, config.fal_h) if config.observers else None)
    return CascadeController("nlesoppftc", airframe, laws, observers, config.safeguards, informed)


#: the registry's factory (quadftc.control.registry): configurations "tuned" (default) and "paper"
CONTROLLER = Configurable("nlesoppftc", CONFIGS, build, default="tuned")
