"""Robot model layer, forward kinematics of the hybrid robot (seed 001, eq. 1 and Table 2); no I/O, no
clock. It owns `FkResult` and `ForwardKinematics`: q_z from the three leg tips (eq. 1), then Newton's method
(3x3, plain floats) on the planar constraints of the platform (PA1: |p + Q b_i - s_i| = l_i; PA2/PA3:
(Q n_i)^T (s_i - p - Q b_i) = 0) from the previous solution fitted rigidly onto the new tips, the
redundant parameters in closed form; `forward` runs in the cycle, never raises and never returns NaN. The
solve is the compiled kernel `kernels.fk_solve`; this module checks the inputs and words its failure codes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hilgate import compiled
from hilgate.compiled import f64
from hilgate.machines.hybrid import kernels as K
from hilgate.machines.hybrid.description import HybridDescription, Pose
from hilgate.machines.hybrid.leg_kinematics import LegKinematics
from hilgate.machines.hybrid.platform_geometry import PlatformGeometry


@dataclass(slots=True)
class FkResult:
    """Result of `HybridKinematics.forward`: the pose, whether it can be trusted, and why not."""

    ok: bool
    pose: Pose
    iterations: int
    residual: float  # norm of the planar constraint vector at the returned pose, m
    reason: str = ""


class ForwardKinematics:
    """Forward kinematics of one robot: the legs' tips, then the platform's planar problem (module docstring).

    Settings from the description's [fk] table: tolerance, max_iterations, condition_limit and the accepted
    range of the redundant parameters, `r_accept` (their limits widened by the margin: the other assembly
    modes of the platform are far outside). In the cycle: `forward` and `forward_into` (never raise, never
    return NaN).
    """

    def __init__(self, desc: HybridDescription, platform: str, legs: LegKinematics,
                 geometry: PlatformGeometry) -> None:
        self.desc = desc
        self.platform = platform
        self._legs = legs
        self._geometry = geometry
        lo, hi = geometry.redundancy_limits
        margin = desc.fk.redundancy_margin * (hi - lo)
        self._tol = desc.fk.tolerance
        self._max_iter = desc.fk.max_iterations
        self._cond_limit = desc.fk.condition_limit
        self.r_accept = (lo - margin, hi + margin)
        self.info = np.zeros(K.FK_INFO)  # fk_solve's
        self._head = self.info[:2]  # its iterations and residual, read by one tolist()

    @property
    def r_accept(self) -> tuple[float, float]:
        return self._r_accept

    @r_accept.setter
    def r_accept(self, value: tuple[float, float]) -> None:
        self._r_accept = (float(value[0]), float(value[1]))
        self._geometry.fk_settings = (self._tol, float(self._max_iter), self._cond_limit, *self._r_accept)

    def forward(self, theta9: np.ndarray | list[float], guess: Pose) -> FkResult:
        """Platform pose and redundant parameters from the nine joint angles; runs inside the cycle.

        Newton's method on the planar constraints (see the module docstring), started from `guess` (the
        previous solution: its redundant parameters, its platform fitted rigidly onto the new tips); if
        that fails, once more from the neutral platform fitted onto the tips. A solution is accepted when
        |f| <= tolerance, one more Newton step has brought |f| to rounding level (quadratic convergence,
        which fails near singularities), the Newton matrix is well conditioned and every redundant
        parameter is within its limits widened by the margin (other assembly modes are far outside).
        `iterations` counts the Newton steps, the polishing step included.
        Never raises, never returns NaN: on failure ok is False, `reason` says why and `pose` is a copy of
        the guess (the home pose if the guess is not a finite pose).
        """
        out = Pose(_empty(3), _empty((3, 3)), _empty(3))
        code, it, res, reason = self.forward_into(theta9, guess, out)
        if code == _FK_OK:
            return FkResult(True, out, it, res, "")
        return self._fail(guess, it, res, reason)

    def forward_into(self, theta9: np.ndarray | list[float], guess: Pose, out: Pose
                     ) -> tuple[int, int, float, str]:
        """`forward` writing the solution into out's arrays (float64, C-contiguous; they may be the guess's:
        they are written only on success). Returns (code, iterations, residual, reason): code K.FK_OK or a
        failure, whose reason is worded here. Once the kernels are compiled (hilgate.compiled.is_frozen) the
        arrays go to the kernel unchecked: numba rejects any type but its signature's (TypeError) and the kernel
        any size but its own (FK_BAD_SHAPE); either sends them through the checks and conversions of `_settle`."""
        code = _FK_BAD_SHAPE
        if compiled.is_frozen(_fk_solve):
            try:
                code = _fk_solve(self._legs.params, self._geometry.params, theta9, guess.p, guess.Q, guess.r, out.p,
                                 out.Q, out.r, self.info)
            except (AttributeError, TypeError):
                code = _FK_BAD_SHAPE
            if code == _FK_OK:
                it, res = self._head.tolist()
                return _FK_OK, int(it), res, ""
        return self._settle(code, theta9, guess, out)

    def _settle(self, code: int, theta9: np.ndarray | list[float], guess: Pose, out: Pose
                ) -> tuple[int, int, float, str]:
        """forward_into's result after the unchecked call's code: a failure of the kernel worded; FK_BAD_SHAPE
        (refused, or not made before the kernels are compiled) the inputs checked and converted, then the
        kernel."""
        info = self.info
        if code != _FK_BAD_SHAPE:
            return code, int(info[0]), float(info[1]), self.reason(code, info)
        th = theta9
        if not (type(th) is np.ndarray and th.dtype is F64 and th.shape == (9,) and th.flags.c_contiguous
                and th.flags.writeable):
            try:
                th = f64(theta9)
            except (TypeError, ValueError):
                return K.FK_NOT_FINITE, 0, math.inf, "joint vector is not 9 finite angles"
            if th.shape != (9,):
                return K.FK_NOT_FINITE, 0, math.inf, "joint vector is not 9 finite angles"
        try:
            gp, gQ, gr = guess.p, guess.Q, guess.r
        except AttributeError:
            return K.FK_BAD_GUESS, 0, math.inf, "guess is not a Pose"
        if not (_is_vec(gp, 3) and _is_vec(gr, 3) and type(gQ) is np.ndarray and gQ.dtype is F64
                and gQ.shape == (3, 3) and gQ.flags.c_contiguous and gQ.flags.writeable):
            try:
                gp = f64(gp).reshape(3)
                gQ = f64(gQ).reshape(3, 3)
            except (TypeError, ValueError):
                return K.FK_BAD_GUESS, 0, math.inf, "guess is not a Pose"
            try:
                gr = f64(gr)
            except (TypeError, ValueError):
                gr = np.full(3, math.nan)  # no redundancy to fit: the start is the guess's position
            if gr.shape != (3,):
                return K.FK_BAD_GUESS, 0, math.inf, f"malformed input (guess r of shape {gr.shape})"
        code = K.fk_solve(self._legs.params, self._geometry.params, th, gp, gQ, gr, out.p, out.Q, out.r, info)
        if code == K.FK_OK:
            return code, int(info[0]), float(info[1]), ""
        if code == K.FK_BAD_SHAPE:
            return code, 0, math.inf, "malformed input (the pose to write into is not p (3,), Q (3, 3), r (3,))"
        return code, int(info[0]), float(info[1]), self.reason(code, info)

    def reason(self, code: int, info: np.ndarray) -> str:
        """The words of a kernels.fk_solve failure code (its info: the Newton codes of both starts)."""
        if code == K.FK_NOT_FINITE:
            return "joint vector is not 9 finite angles"
        if code == K.FK_COLLINEAR:
            return "the three leg tips are collinear (no platform plane)"
        if code == K.FK_BAD_GUESS:
            return "guess orientation is not a rotation matrix"
        first = self.newton_reason(int(info[2]), float(info[3]), int(info[4]))
        second = self.newton_reason(int(info[5]), float(info[6]), int(info[7]))
        return f"{first}; from the neutral fit: {second}"

    def newton_reason(self, code: int, value: float, leg: int) -> str:
        """The words of a Newton failure code (value: |f|, the condition number or the redundant parameter)."""
        if code == K.N_DIVERGED:
            return "the iteration diverged (non-finite residual)"
        if code == K.N_SLOW:
            return (f"slow convergence (|f| = {value:.3g} m after the polishing step): near a singularity of the "
                    "platform")
        if code == K.N_NOCONV:
            return f"no convergence in {self._max_iter} iterations (|f| = {value:.3g} m > {self._tol:.3g} m)"
        if code == K.N_ILLCOND:
            return (f"ill-conditioned platform constraints (condition number {value:.3g} > "
                    f"{self._cond_limit:.3g}): near a singularity")
        return (f"leg {leg + 1}: redundant parameter {self._geometry.format_redundancy(value)} far outside its "
                "limits (another assembly mode of the platform)")

    def _fail(self, guess: Pose, iterations: int, residual: float, reason: str) -> FkResult:
        try:
            pose = Pose(np.array(guess.p, dtype=float).reshape(3),
                        np.array(guess.Q, dtype=float).reshape(3, 3),
                        np.array(guess.r, dtype=float).reshape(3))
            finite = bool(np.all(np.isfinite(pose.p)) and np.all(np.isfinite(pose.Q))
                          and np.all(np.isfinite(pose.r)))
        except (AttributeError, TypeError, ValueError):
            finite = False
        if not finite:
            pose = self.desc.home_pose(self.platform)
        res = residual if math.isfinite(residual) else 1e300
        return FkResult(False, pose, iterations, res, reason)

    def newton(self, cx: float, cy: float, phi: float, sig: list[tuple[float, float]]
               ) -> tuple[float, float, float, str | None, int, float, list[float]]:
        """Newton on the planar constraints (kernels.newton); returns (cx, cy, phi, failure reason or None,
        steps, |f|, r)."""
        r = np.zeros(3)
        cx, cy, phi, code, steps, res, value = K.newton(self._geometry.params, float(cx), float(cy), float(phi),
                                                        np.array(sig, dtype=float).reshape(3, 2), r)
        if code == K.N_OK:
            return cx, cy, phi, None, int(steps), res, r.tolist()
        if code == K.N_MODE:
            why = self.newton_reason(int(code), float(r[int(value)]), int(value))
        else:
            why = self.newton_reason(int(code), value if code == K.N_ILLCOND else res, 0)
        return cx, cy, phi, why, int(steps), res, []


F64 = np.dtype(np.float64)
_fk_solve = K.fk_solve
_empty = np.empty
_FK_OK, _FK_BAD_SHAPE = K.FK_OK, K.FK_BAD_SHAPE


def _is_vec(x: object, n: int) -> bool:
    return (type(x) is np.ndarray and x.dtype is F64 and x.shape == (n,) and x.flags.c_contiguous
            and x.flags.writeable)
