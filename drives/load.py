"""Drive side, the motor's load: the `AxisLoad` interface a drive acts on, and a simple inertia for tests.

No CANopen here. A load never reads a clock: `InertiaLoad.step(dt_s)` is advanced by whoever owns time
(a test, or the plant through `DriveEmulator(on_cycle=...)`).
"""

from __future__ import annotations

import math
from typing import Protocol


class AxisLoad(Protocol):
    """What a drive's motor is attached to (the MuJoCo plant provides one per motor).

    Optional: `set_holding_brake(engaged: bool) -> None`, the motor's spring-applied holding brake (engaged:
    the brake holds the motor; released: it turns freely). A load without that method has no brake; the drive
    looks for it once, with getattr, when it is constructed, and calls it only when its brake output changes
    (and once at power-on). Not a protocol member, so that a load without a brake still is an AxisLoad.
    Optional too: `bank_link()`, the arrays a bank of drives (`drives.bank`) may read and write instead of calling
    `read` and `apply_torque` (`plant.core.MotorAxis.bank_link` says what it returns).
    """

    def read(self) -> tuple[float, float]:
        """True motor angle (rad, zero at the joint's zero) and velocity (rad/s)."""
        ...

    def apply_torque(self, torque_nm: float) -> None:
        """Motor torque (N·m) to act until the next call."""
        ...


class InertiaLoad:
    """A rigid inertia with viscous damping: J dω/dt = τ − b ω, and an ideal holding brake.

    Inputs: `apply_torque(torque_nm)` (held, zero-order), `set_holding_brake(engaged)`, `step(dt_s)`.
    Outputs: `read()`, `holding_brake_engaged`. Integration is exact for the linear ODE over a step with
    constant torque. The brake is ideal (infinite holding torque): while it is engaged the inertia stands
    still where it is (velocity 0 from the moment it engages, angle fixed) and the applied torque is
    ignored; it starts released (a drive engages it when it powers on).
    """

    def __init__(self, inertia_kgm2: float, damping_nms: float = 0.0, *, angle_rad: float = 0.0,
                 velocity_rad_s: float = 0.0) -> None:
        if not inertia_kgm2 > 0.0:
            raise ValueError(f"inertia_kgm2 (={inertia_kgm2}) must be > 0")
        if damping_nms < 0.0:
            raise ValueError(f"damping_nms (={damping_nms}) must be >= 0")
        self.inertia_kgm2 = inertia_kgm2
        self.damping_nms = damping_nms
        self.angle_rad = angle_rad
        self.velocity_rad_s = velocity_rad_s
        self.torque_nm = 0.0
        self.holding_brake_engaged = False

    def read(self) -> tuple[float, float]:
        return self.angle_rad, self.velocity_rad_s

    def apply_torque(self, torque_nm: float) -> None:
        self.torque_nm = torque_nm

    def set_holding_brake(self, engaged: bool) -> None:
        """Engage (the inertia stops and stays) or release the holding brake."""
        self.holding_brake_engaged = bool(engaged)
        if self.holding_brake_engaged:
            self.velocity_rad_s = 0.0

    def step(self, dt_s: float) -> None:
        """Advance by dt_s with the torque last applied (nothing moves while the brake is engaged)."""
        if self.holding_brake_engaged:
            self.velocity_rad_s = 0.0
            return
        j, b, tau, w0 = self.inertia_kgm2, self.damping_nms, self.torque_nm, self.velocity_rad_s
        if b == 0.0:
            w1 = w0 + tau / j * dt_s
            self.angle_rad += 0.5 * (w0 + w1) * dt_s
        else:
            w_inf = tau / b
            decay = math.exp(-b / j * dt_s)
            w1 = w_inf + (w0 - w_inf) * decay
            self.angle_rad += w_inf * dt_s + (w0 - w_inf) * (j / b) * (1.0 - decay)
        self.velocity_rad_s = w1
