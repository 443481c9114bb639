"""Robot model layer, geometry of the hybrid robot's platform (Table 1 of seed 001); no I/O, no clock. It
owns the platform constants of one type (PA1: revolute redundant joints at b_i with links l_i; PA2/PA3:
sliders along t_i with normals n_i), the spherical joints for given redundant parameters in the platform
frame and in the base frame, the redundant parameters of tips in the platform plane, the planar
constraints' conditioning, and the platform's frames. The formulas are the compiled kernels of
hilgate.machines.hybrid.kernels; `params` packs the constants for them (PLAT layout; packed again when a constant is
rebound).
"""

from __future__ import annotations

import math

import numpy as np

from hilgate.compiled import f64
from hilgate.machines.hybrid import kernels as K
from hilgate.machines.hybrid.description import Pose, PrismaticPlatform, RevolutePlatform
from hilgate.machines.hybrid.rotations import rotation_zyx


class PlatformGeometry:
    """The platform of one type ('pa1', 'pa2' or 'pa3'), its constants read once from the description.

    Constants: revolute, b (3, 3) rows b_i and their floats b2 (x, y), b3; alpha (rad) and lengths l_i (m,
    PA1); t, n (3, 3) rows t_i, n_i and their floats t2, n2, t3, n3, nb = n_i.b_i (PA2/PA3);
    redundancy_limits, redundancy_neutral, redundancy_unit; scale = the joint radius (m), which makes the
    rotation column of the planar constraints dimensionless. Every method is a pure function of these.
    """

    params: np.ndarray  # the constants in the kernels' PLAT layout (packed again when a constant is rebound)

    def __init__(self, plat: RevolutePlatform | PrismaticPlatform) -> None:
        self.revolute = plat.kind == "revolute"
        b = plat.joint_points()
        self.b = b  # (3, 3) rows b_i, platform frame
        self.b2 = [(float(r[0]), float(r[1])) for r in b]
        self.b3 = [(float(r[0]), float(r[1]), float(r[2])) for r in b]
        self.alpha = [math.radians(a) for a in plat.joint_azimuths_deg]
        lo, hi = plat.redundancy_limits()
        self.redundancy_limits = (lo, hi)
        self.redundancy_neutral = plat.redundancy_neutral()
        self.redundancy_unit = "rad" if self.revolute else "m"
        self.scale = plat.joint_radius_m  # characteristic length: makes the rotation column dimensionless
        if isinstance(plat, RevolutePlatform):
            self.lengths = [float(x) for x in plat.link_lengths_m]
            self.inv_lengths = [1.0 / x for x in self.lengths]
            self.half_lengths = [0.5 * x for x in self.lengths]
            self.t = np.zeros((3, 3))
            self.n = np.tile([0.0, 0.0, 1.0], (3, 1))
            self.n2: list[tuple[float, float]] = []
            self.t2: list[tuple[float, float]] = []
            self.nb: list[float] = []
        else:
            self.lengths = []
            self.inv_lengths = []
            self.half_lengths = []
            self.t = plat.axes()
            self.n = plat.normals()
            self.t2 = [(float(r[0]), float(r[1])) for r in self.t]
            self.n2 = [(float(r[0]), float(r[1])) for r in self.n]
            self.nb = [float(self.n[i] @ b[i]) for i in range(3)]
        self.t3 = [(float(r[0]), float(r[1]), float(r[2])) for r in self.t]
        self.n3 = [(float(r[0]), float(r[1]), float(r[2])) for r in self.n]

        self.fk_settings: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
        self._pack()

    def __setattr__(self, name: str, value: object) -> None:
        object.__setattr__(self, name, value)
        if name != "params" and "params" in self.__dict__:  # a constant rebound after construction
            self._pack()

    def _pack(self) -> None:
        """`params` from the constants: a new array (a copy's rebinding leaves the original's alone); a plain
        attribute, so that the cycle's kernels read it without a property's call."""
        P = np.zeros(K.PLAT_SIZE)
        P[K.REV] = float(self.revolute)
        P[K.SCALE] = self.scale
        P[K.B3:K.B3 + 9] = np.asarray(self.b, dtype=float).reshape(9)
        P[K.ALPHA:K.ALPHA + 3] = self.alpha
        if self.revolute:
            P[K.LEN:K.LEN + 3] = self.lengths
            P[K.INVLEN:K.INVLEN + 3] = self.inv_lengths
            P[K.HALFLEN:K.HALFLEN + 3] = self.half_lengths
        P[K.T3:K.T3 + 9] = np.asarray(self.t, dtype=float).reshape(9)
        P[K.N3:K.N3 + 9] = np.asarray(self.n, dtype=float).reshape(9)
        if not self.revolute:
            P[K.NB:K.NB + 3] = np.einsum("ij,ij->i", np.asarray(self.n, dtype=float), np.asarray(self.b))
        P[[K.TOL, K.MAXIT, K.CONDLIM, K.RACC_LO, K.RACC_HI]] = self.fk_settings
        P[K.RLIM_LO], P[K.RLIM_HI] = self.redundancy_limits
        object.__setattr__(self, "params", P)
        neutral = self.local_tips2([self.redundancy_neutral] * 3)  # reads the constants above, not NEUT
        P[K.NEUT:K.NEUT + 6] = np.asarray(neutral).reshape(6)

    def platform_tips_local(self, r: np.ndarray) -> np.ndarray:
        """(3, 3) rows: the spherical joints in the platform frame for redundant parameters r (Table 1)."""
        out = np.empty((3, 3))
        K.local_tips(self.params, _f64(r, 3), out)
        return out

    def local_tips2(self, r: list[float]) -> list[tuple[float, float]]:
        """The spherical joints in the platform plane (x', y') for redundant parameters r."""
        return [(float(x), float(y)) for x, y, _ in self.platform_tips_local(np.asarray(r, dtype=float))]

    def platform_tips(self, pose: Pose) -> np.ndarray:
        """(3, 3) rows s_i = p + Q (...) of Table 1: the spherical joints in the base frame."""
        out = np.empty((3, 3))
        K.platform_tips(self.params, _f64(pose.p, 3), _f64(pose.Q, 9).reshape(3, 3), _f64(pose.r, 3), out)
        return out

    def redundant_joint_points(self, pose: Pose) -> np.ndarray:
        """(3, 3) rows p + Q b_i: the redundant joints (PA1) or neutral slider points (PA2, PA3)."""
        return pose.p[None, :] + self.b @ pose.Q.T

    def format_redundancy(self, v: float) -> str:
        """A redundant parameter for messages: beta in deg (PA1) or d in mm (PA2/PA3)."""
        return f"beta {math.degrees(v):.3f} deg" if self.revolute else f"d {v * 1000:.3f} mm"

    def platform_condition(self, pose: Pose) -> float:
        """Condition number (infinity norm, rotation scaled by the joint radius) of the planar constraints.

        It depends on the redundant parameters only (the constraints are invariant under rigid motions).
        """
        return self.condition_at(self.local_tips2([float(x) for x in pose.r]))

    def condition_at(self, local: list[tuple[float, float]]) -> float:
        """platform_condition for the spherical joints `local` in the platform plane (local_tips2)."""
        return float(K.condition_at(self.params, np.array(local, dtype=float).reshape(3, 2)))

    def platform_frames(self, pose: Pose) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World placements (R, origin) of the platform body and its redundant links/sliders.

        Keys: body, then link_1..link_3 (PA1, origin at the redundant joint, x towards S_i) or
        slider_1..slider_3 (PA2/PA3, origin at S_i, x along t_i).
        """
        out = {"body": (pose.Q.copy(), pose.p.copy())}
        s = self.platform_tips(pose)
        for i in range(3):
            if self.revolute:
                R = pose.Q @ rotation_zyx(self.alpha[i] + float(pose.r[i]), 0.0, 0.0)
                out[f"link_{i + 1}"] = (R, pose.p + pose.Q @ self.b[i])
            else:
                ang = math.atan2(self.t[i, 1], self.t[i, 0])
                out[f"slider_{i + 1}"] = (pose.Q @ rotation_zyx(ang, 0.0, 0.0), s[i])
        return out



def _f64(x: object, n: int) -> np.ndarray:
    """x as n values the kernels take (compiled.f64)."""
    return f64(x).reshape(n)
