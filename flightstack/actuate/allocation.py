"""Control allocation: U = (U1..U4) -> motor thrusts F, the paper's (3a) and (3b), with motor limits.

Frames and units: body FLU (x forward, y left, z up); motor positions in m; thrusts in N along +z_body.
U1 = sum(F)/m [m/s^2], U2 = tau_x/Ixx, U3 = tau_y/Iyy, U4 = tau_z/Izz [rad/s^2], as in (3a).

The effectiveness matrix Lambda of (3a) is built once from the geometry; its minimum-norm right inverse
P = Lambda^T (Lambda Lambda^T)^-1 of (3b) is cached as plain tuples, so the per-tick ``allocate`` uses no
NumPy: for a quad, allocate + thrust curve measured 4.7 us median in plain floats against 11 us for the
same fast path in NumPy (perf_counter_ns over 20000 calls, x86 dev machine).

"Feasible" below means: the (3b) solution F = P U lies in [0, thrust_max_n] for every motor. For a quad
(n = 4) Lambda is square and this is the same as "some F in the limits gives U". For n > 4 the null space
of Lambda could reach a few more U; this allocator does not search it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from operator import mul
from typing import NamedTuple

import numpy as np

# Relative tolerance on singular values of the normalised geometry matrix (see effectiveness_rank).
_RANK_RTOL = 1e-9


@dataclass(frozen=True, slots=True)
class MotorGeometry:
    """One rotor: position in the body FLU frame [m] and spin direction.

    spin = +1: counter-clockwise seen from above (rotor angular velocity along +z_body);
    spin = -1: clockwise. A CCW rotor's reaction torque on the body is along -z.
    """

    position_m: tuple[float, float]
    spin: int


class AllocationResult(NamedTuple):
    """Output of ``Allocator.allocate`` (a NamedTuple: one is built every attitude tick, and a frozen dataclass
    costs ~2x a tuple to build).

    thrust_n: motor thrusts [N], same order as the geometry, each in [0, thrust_max_n].
    saturated: True when the requested U was not feasible (any of saturated_axes).
    saturated_axes: per axis (U1, U2, U3, U4), True when that component could not be achieved.
    achieved: Lambda F of the commanded thrusts, (U1 [m/s^2], U2, U3, U4 [rad/s^2]) of (3a).
    """

    thrust_n: tuple[float, ...]
    saturated: bool
    saturated_axes: tuple[bool, bool, bool, bool]
    achieved: tuple[float, float, float, float]


def _check_geometry(motors: Sequence[MotorGeometry]) -> None:
    if len(motors) < 4:
        raise ValueError(f"allocation needs at least 4 motors, got {len(motors)}")
    for i, mg in enumerate(motors):
        if mg.spin not in (1, -1):
            raise ValueError(f"motor {i}: spin must be +1 (CCW) or -1 (CW), got {mg.spin!r}")
        x, y = mg.position_m
        if not (np.isfinite(x) and np.isfinite(y)):
            raise ValueError(f"motor {i}: position_m must be finite, got {mg.position_m!r}")


def effectiveness_matrix(
    motors: Sequence[MotorGeometry],
    mass_kg: float,
    inertia_kgm2: tuple[float, float, float],
    yaw_moment_m: float,
) -> np.ndarray:
    """Lambda of (3a), shape (4, n), body FLU.

    Rows: 1/m; y_i/Ixx (tau_x = y F); -x_i/Iyy (tau_y = -x F); c_i/Izz with c_i = -spin_i * yaw_moment_m.

    Args:
        motors: rotor geometry, n >= 4.
        mass_kg: vehicle mass [kg].
        inertia_kgm2: principal moments of inertia (Ixx, Iyy, Izz) [kg m^2].
        yaw_moment_m: rotor drag-torque to thrust ratio [N m / N = m].
    """
    _check_geometry(motors)
    ixx, iyy, izz = inertia_kgm2
    lam = np.empty((4, len(motors)))
    for i, mg in enumerate(motors):
        x, y = mg.position_m
        lam[0, i] = 1.0 / mass_kg  # (3a) row 1
        lam[1, i] = y / ixx  # (3a) roll row: +z force at (x, y) gives tau_x = y F
        lam[2, i] = -x / iyy  # (3a) pitch row: tau_y = -x F
        lam[3, i] = -mg.spin * yaw_moment_m / izz  # (3a) yaw row: c_i = -spin_i * yaw_moment_m
    return lam


def effectiveness_rank(motors: Sequence[MotorGeometry]) -> int:
    """Rank of Lambda of (3a) for this geometry; allocation needs 4.

    Positive row scalings (mass, inertias, yaw moment) do not change the rank, so the rank is computed on
    the normalised matrix [1; y/L; -x/L; -spin] (L = largest arm) with a relative tolerance, which keeps
    the answer independent of units and of the inertia values.
    """
    _check_geometry(motors)
    arm = max(max(abs(mg.position_m[0]), abs(mg.position_m[1])) for mg in motors)
    if arm == 0.0:
        arm = 1.0
    g = np.array(
        [[1.0, mg.position_m[1] / arm, -mg.position_m[0] / arm, -float(mg.spin)] for mg in motors]
    ).T
    sv = np.linalg.svd(g, compute_uv=False)
    return int(np.sum(sv > _RANK_RTOL * sv[0]))


class Allocator:
    """Allocation (3a)/(3b) with per-motor limits [0, thrust_max_n] and a stated desaturation policy.

    Desaturation policy (attitude authority before collective thrust, as PX4/ArduPilot do):

    1. If U is feasible, F = P U of (3b) exactly (no change to any axis).
    2. Otherwise roll and pitch (U2, U3) are kept exactly whenever some yaw between 0 and the requested U4
       lets them fit; yaw is then the largest fraction of U4 that fits (same sign, never amplified).
    3. If roll/pitch alone (with no yaw) cannot fit, (U2, U3) are scaled by one common factor (direction
       kept) to the largest that fits with zero yaw; then yaw gets whatever still fits.
    4. In every case the collective U1 is moved, up or down, to the nearest value that keeps all motors
       within [0, thrust_max_n]; it is the lowest-priority axis.

    The collective direction is the (3b) solution for pure U1 (P e1), which produces no torque even for an
    unbalanced geometry; a geometry for which that direction needs a motor at zero or negative thrust is
    rejected. Inputs with a magnitude far beyond what the motors can produce (or NaN) are clipped (NaN
    to 0) before allocation and flagged, so the output is always finite and within limits.

    Args:
        motors: rotor geometry (body FLU), n >= 4; output order follows it.
        mass_kg: vehicle mass [kg], > 0.
        inertia_kgm2: principal moments of inertia (Ixx, Iyy, Izz) [kg m^2], each > 0.
        yaw_moment_m: rotor drag torque per unit thrust [N m / N], > 0 (c_i = -spin_i * yaw_moment_m).
        thrust_max_n: per-motor thrust limit [N], > 0 (Table 1: 5.4 N).

    Attributes:
        effectiveness: Lambda of (3a), read-only ndarray (4, n).
        pseudo_inverse: Lambda^T (Lambda Lambda^T)^-1 of (3b), read-only ndarray (n, 4).
    """

    __slots__ = (
        "n_motors",
        "thrust_max_n",
        "effectiveness",
        "pseudo_inverse",
        "_a",
        "_cols",
        "_m",
        "_m_uniform",
        "_pairs",
        "_tol",
        "_row2",
        "_row3",
        "_row4",
        "_inv_mass",
        "_u_lim",
        "_motor_rows",
    )

    def __init__(
        self,
        motors: Sequence[MotorGeometry],
        mass_kg: float,
        inertia_kgm2: tuple[float, float, float],
        yaw_moment_m: float,
        thrust_max_n: float,
    ) -> None:
        if not mass_kg > 0.0:
            raise ValueError(f"mass_kg must be > 0, got {mass_kg!r}")
        if len(inertia_kgm2) != 3 or not all(v > 0.0 for v in inertia_kgm2):
            raise ValueError(f"inertia_kgm2 must be three values > 0, got {inertia_kgm2!r}")
        if not yaw_moment_m > 0.0:
            raise ValueError(f"yaw_moment_m must be > 0, got {yaw_moment_m!r}")
        if not thrust_max_n > 0.0:
            raise ValueError(f"thrust_max_n must be > 0, got {thrust_max_n!r}")
        motors = tuple(motors)
        rank = effectiveness_rank(motors)
        if rank < 4:
            raise ValueError(
                f"motor geometry gives rank(Lambda) = {rank} < 4: roll, pitch, yaw and thrust cannot be "
                "controlled independently (motors on one line, or all spinning the same way?)"
            )
        lam = effectiveness_matrix(motors, mass_kg, inertia_kgm2, yaw_moment_m)
        pinv = lam.T @ np.linalg.inv(lam @ lam.T)  # (3b)
        a = pinv[:, 0]
        if not np.all(a > 1e-9 * np.max(np.abs(a))):
            raise ValueError(
                "motor geometry cannot produce pure collective thrust with every motor pushing "
                f"(P e1 = {a.tolist()}); check positions and spins"
            )
        n = len(motors)
        self.n_motors = n
        self.thrust_max_n = float(thrust_max_n)
        self.effectiveness = lam.copy()
        self.effectiveness.setflags(write=False)
        self.pseudo_inverse = pinv.copy()
        self.pseudo_inverse.setflags(write=False)

        # Hot-path caches, plain floats. Work in "collective units": G_i = F_i / a_i, so the collective U1
        # adds the same amount to every G_i and motor i's limits become [0, M_i], M_i = thrust_max / a_i.
        self._a = tuple(float(v) for v in a)
        self._cols = tuple(
            (float(pinv[i, 1] / a[i]), float(pinv[i, 2] / a[i]), float(pinv[i, 3] / a[i])) for i in range(n)
        )
        self._m = tuple(float(thrust_max_n / a[i]) for i in range(n))
        self._m_uniform = self._m[0] if max(self._m) - min(self._m) <= 1e-12 * max(self._m) else None
        self._pairs = tuple((i, j) for i in range(n) for j in range(n) if i != j)
        # Slack for rounding in the saturated path: after roll/pitch are scaled to exactly fill a motor's
        # range, the pair constraints hold with equality, and a 1-ulp negative residue must not read as
        # "no yaw fits". The excess it allows (1e-14 of the range, ~50 ulp) is clamped away in _finish.
        self._tol = 1e-14 * max(self._m)
        self._row2 = tuple(float(v) for v in lam[1])
        self._row3 = tuple(float(v) for v in lam[2])
        self._row4 = tuple(float(v) for v in lam[3])
        self._inv_mass = 1.0 / float(mass_kg)
        # per motor: (a_i, Lambda[1, i], Lambda[2, i], Lambda[3, i]) for _finish's one pass
        self._motor_rows = tuple(zip(self._a, self._row2, self._row3, self._row4))
        # No feasible U has a component beyond what all motors at full thrust can give; inputs beyond
        # 1e3 times that are clipped so that products cannot overflow (the result is flagged anyway).
        self._u_lim = tuple(float(1e3 * thrust_max_n * np.sum(np.abs(lam[r]))) for r in range(4))

    def fast_tables(self) -> tuple:
        """The fast path's constants, for a caller that runs it inline (flightstack/actuate/stage.py): (the input
        limits (U1..U4), per motor (P2, P3, P4)_i / a_i, the uniform collective range M or None, per motor
        (a_i, Lambda[1..3, i]), thrust_max_n [N], 1 / mass [1/kg]). Read-only tuples and floats fixed at
        construction."""
        return self._u_lim, self._cols, self._m_uniform, self._motor_rows, self.thrust_max_n, self._inv_mass

    def allocate(self, u1: float, u2: float, u3: float, u4: float) -> AllocationResult:
        """Motor thrusts [N] for U = (U1 [m/s^2], U2, U3, U4 [rad/s^2]) by (3b) and the policy above."""
        l1, l2, l3, l4 = self._u_lim
        if not (-l1 <= u1 <= l1 and -l2 <= u2 <= l2 and -l3 <= u3 <= l3 and -l4 <= u4 <= l4):
            return self._allocate_clipped(u1, u2, u3, u4)
        # (3b) without U1, in collective units: w_i = (P2 U2 + P3 U3 + P4 U4)_i / a_i
        w = []  # a loop, not a comprehension: in Python 3.11 a comprehension is a function call (~0.2 µs)
        for c2, c3, c4 in self._cols:
            w.append(u2 * c2 + u3 * c3 + u4 * c4)
        lo = -min(w)
        mu = self._m_uniform
        hi = mu - max(w) if mu is not None else min([m - wi for m, wi in zip(self._m, w)])
        if lo <= hi:
            # Roll, pitch and yaw fit together; only the collective may need to move.
            if u1 < lo:
                return self._finish(lo, w, True, False, False, False)
            if u1 > hi:
                return self._finish(hi, w, True, False, False, False)
            return self._finish(u1, w, False, False, False, False)
        return self._desaturate(u1, u2, u3, u4, False, False, False, False)

    # ------------------------------------------------------------------ slow paths (saturation only)

    def _allocate_clipped(self, u1: float, u2: float, u3: float, u4: float) -> AllocationResult:
        """Clip out-of-range or NaN inputs (NaN -> 0), then allocate; clipped axes are flagged."""
        us = []
        flags = []
        for u, lim in zip((u1, u2, u3, u4), self._u_lim):
            if -lim <= u <= lim:
                us.append(u)
                flags.append(False)
            else:
                us.append(lim if u > 0.0 else (-lim if u < 0.0 else 0.0))
                flags.append(True)
        return self._desaturate(us[0], us[1], us[2], us[3], *flags)

    def _yaw_range(self, r: Sequence[float], c: Sequence[float]) -> tuple[float, float]:
        """[s_lo, s_hi]: yaw fractions s for which some collective fits G = r + s c in [0, M].

        Feasible iff max_i(-G_i) <= min_j(M_j - G_j), i.e. G_j - G_i <= M_j for all pairs (i, j).
        The result may be empty (s_lo > s_hi); it is intersected with [0, 1].
        """
        m = self._m
        tol = self._tol
        s_lo, s_hi = 0.0, 1.0
        for i, j in self._pairs:
            d = c[j] - c[i]
            g = m[j] + tol - (r[j] - r[i])
            if d > 0.0:
                if g < s_hi * d:
                    s_hi = g / d
            elif d < 0.0:
                if g < s_lo * d:
                    s_lo = g / d
            elif g < 0.0:
                return 1.0, 0.0
        return s_lo, s_hi

    def _desaturate(
        self, u1: float, u2: float, u3: float, u4: float, f1: bool, f2: bool, f3: bool, f4: bool
    ) -> AllocationResult:
        cols = self._cols
        r = [u2 * c2 + u3 * c3 for c2, c3, _ in cols]
        c = [u4 * c4 for _, _, c4 in cols]
        s_lo, s_hi = self._yaw_range(r, c)
        k = 1.0
        if s_lo <= s_hi:
            s = s_hi  # policy 2: roll/pitch kept, the largest yaw that fits
        else:
            # policy 3: roll/pitch alone do not fit; the largest common factor k with k (r_j - r_i) <= M_j
            r_min = min(r)
            for rj, mj in zip(r, self._m):
                d = rj - r_min
                if d * k > mj:
                    k = mj / d
            r = [k * ri for ri in r]
            s_lo, s_hi = self._yaw_range(r, c)
            s = s_hi if s_lo <= s_hi else 0.0
        if s < 0.0:
            s = 0.0
        w = [ri + s * ci for ri, ci in zip(r, c)]
        lo = -min(w)
        hi = min([m - wi for m, wi in zip(self._m, w)])
        if lo > hi:  # only by rounding at the edge of feasibility
            t = 0.5 * (lo + hi)
        elif u1 < lo:
            t = lo
        elif u1 > hi:
            t = hi
        else:
            t = u1
        return self._finish(
            t,
            w,
            f1 or t != u1,
            f2 or (k < 1.0 and u2 != 0.0),
            f3 or (k < 1.0 and u3 != 0.0),
            f4 or (s < 1.0 and u4 != 0.0),
        )

    def _finish(
        self, t: float, w: Sequence[float], f1: bool, f2: bool, f3: bool, f4: bool
    ) -> AllocationResult:
        fmax = self.thrust_max_n
        # The chosen t keeps every motor inside its limits up to rounding; clamp the last ulp away. Lambda F of
        # (3a) is summed motor by motor in one pass, left to right from 0.0: the same additions in the same order
        # as sum() (Python 3.11's float sum is plain left-to-right addition), without its four passes.
        f = []
        s1 = s2 = s3 = s4 = 0.0
        for (ai, r2, r3, r4), wi in zip(self._motor_rows, w):
            fi = ai * (t + wi)
            fi = (fmax if fi > fmax else fi) if fi > 0.0 else 0.0
            f.append(fi)
            s1 += fi
            s2 += r2 * fi
            s3 += r3 * fi
            s4 += r4 * fi
        return _new_result(AllocationResult, (tuple(f), f1 or f2 or f3 or f4, (f1, f2, f3, f4),
                                              (s1 * self._inv_mass, s2, s3, s4)))


_new_result = tuple.__new__  # AllocationResult built without its generated __new__'s extra call (hot path)
