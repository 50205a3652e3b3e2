"""The controller contract: what a control loop gives a controller each step, and gets back.

Every controller that quadftc flies (in process, over MAVLink, in a campaign, in the TUI) is used
through :class:`Controller` and nothing else; the loop (quadftc.loop) never reads a controller's
other attributes. A controller is found by name through :mod:`quadftc.control.registry`.

Frames and units (the paper's, z up; quadftc.common.frames converts at the MAVLink boundary):

- ``state``: 12 floats, x, y, z (m), vx, vy, vz (m/s), phi, theta, psi (ZYX Euler angles, rad),
  p, q, r (the Euler-angle rates, rad/s). Index names: :data:`STATE_NAMES`.
- ``reference``: 12 floats, quadftc.reference.REFERENCE_NAMES: X_d (m), X_d' (m/s), X_d''
  (m/s^2), psi_d (rad), psi_d' (rad/s), psi_d'' (rad/s^2).
- ``faults``: the channel fault status (:class:`ChannelFaults`), given only to a controller whose
  ``informed`` is True (the dashed arrow of the paper's Fig. 2); None otherwise.
- the command: 4 floats, by ``output``: ``"channels"``, U1 thrust (N), U2..U4 roll, pitch, yaw
  torques (N m); or ``"rotors"``, T1..T4 rotor thrusts (N) in the airframe's rotor order.

Lists passed in are the loop's and are overwritten on the next step: copy what you keep. The
command returned may be a list the controller owns and reuses (the loop copies it at once).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")
AXES = ("x", "y", "z", "phi", "theta", "psi")  #: the six tracked axes, in this order everywhere
OUTPUTS = ("channels", "rotors")
#: floats of DEBUG_FLOAT_ARRAY a controller's diagnostics may use (58 minus the loop's 19: errors,
#: funnels, attitude target and command; quadftc.common.mavlink.conventions.DIAG_LOOP_FIELDS)
MAX_DIAGNOSTICS = 39
_FIELD = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,15}\Z")
_TITLE_FORBIDDEN = set(";|,\n")


@dataclass
class ChannelFaults:
    """The channel fault status of eq. (3) that an informed controller is told, per channel
    (thrust, roll, pitch, yaw): the vehicle feels U_eff = (1 - tau) U + bias."""

    tau: list  #: loss of effectiveness, 0..1, 4 floats
    bias: list  #: additive fault u^f: N (thrust), N m (torques), 4 floats

    @classmethod
    def healthy(cls) -> ChannelFaults:
        return cls([0.0] * 4, [0.0] * 4)


@dataclass(frozen=True)
class Panel:
    """Diagnostics plotted together: a title, its fields (names in :meth:`Controller.diagnostics`)
    and their unit. ``per_axis``: the fields are one per axis x, y, z, phi, theta, psi, and a viewer
    shows the selected axis. ``truth = "disturbance"``: a viewer draws the disturbance d that the
    vehicle injects on that axis beside it (m/s^2, rad/s^2), for an estimate of it."""

    title: str
    fields: tuple[str, ...]
    unit: str = ""
    per_axis: bool = False
    truth: str = ""

    def __post_init__(self):
        if not self.fields:
            raise ValueError(f"panel '{self.title}': no fields")
        for text in (self.title, self.unit):
            if set(text) & _TITLE_FORBIDDEN or not (text.isascii() and text.isprintable()):
                raise ValueError(f"panel '{self.title}': titles and units are printable ASCII without ; | ,")
        for name in self.fields:
            if not _FIELD.match(name):
                raise ValueError(f"panel '{self.title}': field {name!r} is not a name of 1-16 letters, digits, _")
        if self.per_axis and len(self.fields) != len(AXES):
            raise ValueError(f"panel '{self.title}': per_axis needs one field per axis {AXES}")
        if self.truth not in ("", "disturbance"):
            raise ValueError(f"panel '{self.title}': truth must be '' or 'disturbance'")


@dataclass(frozen=True)
class DiagnosticsLayout:
    """The diagnostics a controller declares: panels of named fields, at most
    :data:`MAX_DIAGNOSTICS` in all, each name once. :meth:`encode` is the text form that travels
    over MAVLink (quadftc.common.mavlink.conventions) so that a viewer shows what it receives."""

    panels: tuple[Panel, ...] = ()

    def __post_init__(self):
        names = self.fields
        if len(names) > MAX_DIAGNOSTICS:
            raise ValueError(f"{len(names)} diagnostics; at most {MAX_DIAGNOSTICS} fit a DEBUG_FLOAT_ARRAY")
        if len(set(names)) != len(names):
            raise ValueError(f"a diagnostics name appears twice in {names}")

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(name for panel in self.panels for name in panel.fields)

    def encode(self) -> str:
        """``title|unit|flags|f1,f2,...`` per panel, joined by ``;`` (flags: a = per axis, d = truth)."""
        return ";".join(f"{p.title}|{p.unit}|{'a' if p.per_axis else ''}{'d' if p.truth else ''}|{','.join(p.fields)}"
                        for p in self.panels)

    @classmethod
    def decode(cls, text: str) -> DiagnosticsLayout:
        """The inverse of :meth:`encode`; ValueError on anything else."""
        panels = []
        for part in text.split(";") if text else ():
            pieces = part.split("|")
            if len(pieces) != 4 or set(pieces[2]) - set("ad"):
                raise ValueError(f"not a diagnostics panel: {part!r}")
            title, unit, flags, fields = pieces
            panels.append(Panel(title, tuple(fields.split(",")), unit, "a" in flags, "disturbance" if "d" in flags else ""))
        return cls(tuple(panels))


class Diagnostics(Mapping):
    """A fixed-key, read-only mapping over a list of floats the controller overwrites in place:
    what :meth:`Controller.diagnostics` may return without allocating anything per call."""

    def __init__(self, layout: DiagnosticsLayout):
        self.layout = layout
        self.names = layout.fields
        self.values = [0.0] * len(self.names)  #: the controller writes here, in ``names`` order
        self._index = {n: i for i, n in enumerate(self.names)}

    def __getitem__(self, name: str) -> float:
        return self.values[self._index[name]]

    def __iter__(self):
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.names)


@runtime_checkable
class Controller(Protocol):
    """What every controller provides (module docstring: frames, units, ownership of lists).

    A controller is built for one airframe, its *model* of the vehicle (quadftc.common.airframe; with a
    model error it differs from the vehicle's), and one mode (``informed``).
    """

    name: str  #: the name it was found by (quadftc.control.registry), shown in results and viewers
    informed: bool  #: True: the loop passes the channel fault status to :meth:`step`
    output: str  #: "channels" (U1 N, U2..U4 N m) or "rotors" (T1..T4 N)
    layout: DiagnosticsLayout  #: the names and panels of :meth:`diagnostics`
    #: phi_d, theta_d, psi_d (rad): the attitude the controller steers to at its last step (after
    #: reset: 0, 0, psi_d(t0)). The attitude errors of every metric are against it, as the paper's
    #: are against its own phi_d, theta_d; a controller without an attitude loop reports the
    #: attitude its thrust direction implies.
    attitude_target: Sequence[float]

    def reset(self, t: float, state: Sequence[float], reference: Sequence[float]) -> None:
        """Start a flight at time t (s) on the first measured state and reference."""

    def step(self, t: float, state: Sequence[float], reference: Sequence[float],
             faults: ChannelFaults | None = None) -> Sequence[float]:
        """The command for time t (s): 4 floats per ``output``. The step length is the time since
        the previous call (0 on the first call after reset); a dropped sample repeats the state."""

    def diagnostics(self) -> Mapping[str, float]:
        """The current values of ``layout.fields`` (units as the layout's panels say)."""
