"""SMCFTC: the conventional sliding-mode fault-tolerant baseline the paper compares against.

Surface s = e' + lambda e per channel, reaching law s' = -k1 s - k2 sign(s), the same cascade,
eq. (6) and fault inversion as NLESOPPFTC, no funnel. By default it has no observer (the paper's
baseline rejects disturbances through its switching gain only); ``observers=True`` gives it the
same NLESO for an ablation. Gains were tuned on case 1 under the paper's limits.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from quadftc.common.airframe import Airframe
from quadftc.control.cascade import CascadeController, Safeguards
from quadftc.control.nlesoppftc import CHANNELS
from quadftc.control.observer import NLESO
from quadftc.control.registry import Configurable
from quadftc.control.sliding import LinearSlidingLaw


@dataclass(frozen=True)
class LinearChannel:
    """Gains of one channel: lam (1/s), k1 (1/s), k2 (switching gain), boundary layer width."""

    lam: float
    k1: float
    k2: float
    layer: float = 0.0


@dataclass(frozen=True)
class SMCFTCConfig:
    x: LinearChannel = LinearChannel(lam=1.5, k1=2.0, k2=0.5)
    y: LinearChannel = LinearChannel(lam=1.5, k1=2.0, k2=0.5)
    z: LinearChannel = LinearChannel(lam=1.5, k1=2.0, k2=6.0)
    phi: LinearChannel = LinearChannel(lam=20.0, k1=20.0, k2=5.0)
    theta: LinearChannel = LinearChannel(lam=20.0, k1=20.0, k2=5.0)
    psi: LinearChannel = LinearChannel(lam=20.0, k1=20.0, k2=5.0)
    observers: bool = False
    beta_position: tuple[float, float] = (40.0, 4000.0)
    beta_attitude: tuple[float, float] = (60.0, 3600.0)
    fal_alpha: float = 0.5
    fal_h: float = 0.01
    safeguards: Safeguards = field(default_factory=Safeguards)


DEFAULT = SMCFTCConfig()
CONFIGS = {"tuned": DEFAULT, "paper": DEFAULT}


def build(airframe: Airframe, config: SMCFTCConfig = DEFAULT, informed: bool = True) -> CascadeController:
    """A CascadeController running conventional sliding-mode laws with ``config``."""
    laws, observers = [], []
    for i, name in enumerate(CHANNELS):
        ch: LinearChannel = getattr(config, name)
        laws.append(LinearSlidingLaw(ch.lam, ch.k1, ch.k2, ch.layer))
        beta1, beta2 = config.beta_position if i < 3 else config.beta_attitude
        observers.append(NLESO(beta1, beta2, config.fal_alpha, config.fal_h) if config.observers else None)
    return CascadeController("smcftc", airframe, laws, observers, config.safeguards, informed)


#: the registry's factory (quadftc.control.registry): "tuned" and "paper" are both :data:`DEFAULT`
CONTROLLER = Configurable("smcftc", CONFIGS, build, default="tuned")
