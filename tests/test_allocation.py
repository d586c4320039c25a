"""Control allocation: effectiveness matrix (3a), pseudo-inverse (3b), motor limits and desaturation.

Oracles are computed independently in the tests: torques from r x F physics, the minimum-norm solution
from numpy.linalg.pinv, feasibility of a (U2, U3, U4) by scanning the collective with NumPy.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from flightstack.actuate.allocation import (
    Allocator,
    MotorGeometry,
    effectiveness_matrix,
    effectiveness_rank,
)

# Table 1: m = 1.2 kg, 550 mm diameter (arm 0.275 m), F_i in [0, 5.4] N, L/Ixx = 5.07 -> Ixx = 0.0542.
# Izz and the yaw moment are assumptions; these tests depend only on their signs.
MASS = 1.2
INERTIA = (0.0542, 0.0542, 0.09)
YAW_M = 0.016
FMAX = 5.4
ARM = 0.275


def quad_x(arm: float = ARM, offset: tuple[float, float] = (0.0, 0.0)) -> list[MotorGeometry]:
    d = arm / math.sqrt(2.0)
    ox, oy = offset
    return [
        MotorGeometry((d + ox, -d + oy), 1),  # front right, CCW
        MotorGeometry((-d + ox, d + oy), 1),  # rear left, CCW
        MotorGeometry((d + ox, d + oy), -1),  # front left, CW
        MotorGeometry((-d + ox, -d + oy), -1),  # rear right, CW
    ]


def quad_plus(arm: float = ARM, offset: tuple[float, float] = (0.0, 0.0)) -> list[MotorGeometry]:
    ox, oy = offset
    return [
        MotorGeometry((arm + ox, oy), 1),
        MotorGeometry((-arm + ox, oy), 1),
        MotorGeometry((ox, arm + oy), -1),
        MotorGeometry((ox, -arm + oy), -1),
    ]


def hexa_x(arm: float = ARM, offset: tuple[float, float] = (0.0, 0.0)) -> list[MotorGeometry]:
    ox, oy = offset
    out = []
    for k in range(6):
        ang = math.radians(30.0 + 60.0 * k)
        spin = 1 if k % 2 == 0 else -1
        out.append(MotorGeometry((arm * math.cos(ang) + ox, arm * math.sin(ang) + oy), spin))
    return out


GEOMETRIES = {"quad_x": quad_x, "quad_plus": quad_plus, "hexa_x": hexa_x}


def make(motors: list[MotorGeometry], **kw) -> Allocator:
    params = dict(mass_kg=MASS, inertia_kgm2=INERTIA, yaw_moment_m=YAW_M, thrust_max_n=FMAX)
    params.update(kw)
    return Allocator(motors, **params)


@st.composite
def allocators(draw) -> tuple[Allocator, list[MotorGeometry]]:
    """A random quad X / quad + / hexa X: random arm, CoM offset, mass, inertia, yaw moment, motor order."""
    kind = draw(st.sampled_from(sorted(GEOMETRIES)))
    arm = draw(st.floats(0.1, 0.5))
    # CoM offset on a 0.1 mm grid: offsets of 1e-12 m make the saturated problem ill-conditioned
    # (tiny coupling terms decide the yaw), which says nothing about real frames.
    mm = st.integers(-300, 300).map(lambda k: k * 1e-4)
    offset = (draw(mm), draw(mm))
    motors = GEOMETRIES[kind](arm, offset)
    motors = draw(st.permutations(motors))
    alloc = Allocator(
        motors,
        mass_kg=draw(st.floats(0.5, 3.0)),
        inertia_kgm2=(draw(st.floats(0.01, 0.1)), draw(st.floats(0.01, 0.1)), draw(st.floats(0.01, 0.2))),
        yaw_moment_m=draw(st.floats(0.005, 0.05)),
        thrust_max_n=draw(st.floats(2.0, 20.0)),
    )
    return alloc, list(motors)


def pinv_thrust(alloc: Allocator, u) -> np.ndarray:
    """(3b) by NumPy's SVD pseudo-inverse, independent of the allocator's cached inverse."""
    return np.linalg.pinv(np.asarray(alloc.effectiveness)) @ np.asarray(u, dtype=float)


def feasible_with_some_collective(alloc: Allocator, u2: float, u3: float, u4: float) -> bool:
    """Does any U1 make the (3b) solution for (U1, u2, u3, u4) fit in [0, Fmax]? (closed-form interval)."""
    p = np.linalg.pinv(np.asarray(alloc.effectiveness))
    a = p[:, 0]
    w = p[:, 1:] @ np.array([u2, u3, u4])
    lo = np.max(-w / a)
    hi = np.min((alloc.thrust_max_n - w) / a)
    return bool(lo <= hi + 1e-12)


# ---------------------------------------------------------------- (3a): the matrix against physics


@pytest.mark.parametrize("kind", sorted(GEOMETRIES))
def test_effectiveness_matrix_matches_rigid_body_torques(kind: str) -> None:
    """GIVEN random motor thrusts WHEN Lambda F of (3a) is formed THEN it equals (sum F / m, tau / I).

    tau = sum r_i x (0, 0, F_i) + reaction torque (-spin_i * yaw_moment * F_i) z: a CCW rotor pushes the
    body clockwise (Newton's third law on the rotor drag torque).
    """
    rng = np.random.default_rng(3)
    motors = GEOMETRIES[kind](ARM, (0.01, -0.02))
    lam = effectiveness_matrix(motors, MASS, INERTIA, YAW_M)
    for _ in range(5):
        f = rng.uniform(0.0, FMAX, len(motors))
        tau = np.zeros(3)
        for mg, fi in zip(motors, f):
            r = np.array([mg.position_m[0], mg.position_m[1], 0.0])
            tau += np.cross(r, np.array([0.0, 0.0, fi]))
            tau[2] += -mg.spin * YAW_M * fi
        expected = np.array([f.sum() / MASS, tau[0] / INERTIA[0], tau[1] / INERTIA[1], tau[2] / INERTIA[2]])
        np.testing.assert_allclose(lam @ f, expected, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------- (3b): feasible U reproduced exactly


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_feasible_u_reproduced_exactly(data) -> None:
    """GIVEN a random geometry and a U whose (3b) solution lies inside the limits
    WHEN allocated THEN F = Lambda^T (Lambda Lambda^T)^-1 U (3b), Lambda F = U (3a) to 1e-9, no flags."""
    alloc, motors = data.draw(allocators())
    fmax = alloc.thrust_max_n
    f_true = np.array(data.draw(st.lists(st.floats(0.02, 0.98), min_size=len(motors), max_size=len(motors))))
    u = np.asarray(alloc.effectiveness) @ (f_true * fmax)
    f_ref = pinv_thrust(alloc, u)
    assume(np.all(f_ref > 1e-6 * fmax) and np.all(f_ref < fmax * (1 - 1e-6)))  # hexa: null-space part
    res = alloc.allocate(*u)
    f = np.array(res.thrust_n)
    assert len(res.thrust_n) == len(motors)
    np.testing.assert_allclose(f, f_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(alloc.effectiveness) @ f, u, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.achieved, u, rtol=0, atol=1e-9)
    assert not res.saturated
    assert res.saturated_axes == (False, False, False, False)
    assert np.all(f >= 0.0) and np.all(f <= fmax)


@pytest.mark.parametrize("kind", sorted(GEOMETRIES))
def test_pure_collective_produces_no_torque_even_with_com_offset(kind: str) -> None:
    """GIVEN a geometry whose motors are off-centre (CoM offset) WHEN only U1 is asked THEN the torques
    are zero and U1 is met (the collective direction is P e1 of (3b), not 'equal thrusts')."""
    alloc = make(GEOMETRIES[kind](ARM, (0.03, -0.02)))
    res = alloc.allocate(9.81, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(res.achieved, (9.81, 0.0, 0.0, 0.0), atol=1e-9)
    assert len(set(round(f, 9) for f in res.thrust_n)) > 1  # unequal thrusts are needed


# ---------------------------------------------------------------- limits, flags, any input


def _u_strategy(scale: float):
    return st.tuples(
        st.floats(-2 * scale, 4 * scale),
        st.floats(-40 * scale, 40 * scale),
        st.floats(-40 * scale, 40 * scale),
        st.floats(-10 * scale, 10 * scale),
    )


@settings(max_examples=400, deadline=None)
@given(data=st.data(), u=_u_strategy(10.0))
def test_flags_set_exactly_when_infeasible(data, u) -> None:
    """GIVEN random U, many infeasible WHEN allocated THEN F is within [0, Fmax], achieved = Lambda F,
    `saturated` is True iff the (3b) solution violates a limit, and every unflagged axis is met exactly."""
    alloc, motors = data.draw(allocators())
    fmax = alloc.thrust_max_n
    f_ref = pinv_thrust(alloc, u)
    margin = 1e-7 * fmax
    inside = bool(np.all(f_ref >= margin) and np.all(f_ref <= fmax - margin))
    outside = bool(np.any(f_ref < -margin) or np.any(f_ref > fmax + margin))
    assume(inside or outside)  # skip U within rounding of the boundary
    res = alloc.allocate(*u)
    f = np.array(res.thrust_n)
    assert np.all(np.isfinite(f))
    assert np.all(f >= 0.0) and np.all(f <= fmax)
    np.testing.assert_allclose(res.achieved, np.asarray(alloc.effectiveness) @ f, rtol=1e-12, atol=1e-9)
    assert res.saturated == outside
    assert res.saturated == any(res.saturated_axes)
    for j in range(4):
        if not res.saturated_axes[j]:
            assert res.achieved[j] == pytest.approx(u[j], abs=1e-9 * max(1.0, abs(u[j])))


def _polygon_max(rows: list[tuple[float, float, float]], tol: float) -> tuple[float, float] | None:
    """Maximise z0 over the 2-D polygon {z : c0 z0 + c1 z1 <= b for (c0, c1, b) in rows} by enumerating
    vertices (pairwise line intersections). Returns the best vertex, or None if the polygon is empty."""
    best = None
    for i in range(len(rows)):
        for j in range(i + 1, len(rows)):
            a0, a1, ab = rows[i]
            b0, b1, bb = rows[j]
            det = a0 * b1 - a1 * b0
            if abs(det) < 1e-12:
                continue
            z0 = (ab * b1 - a1 * bb) / det
            z1 = (a0 * bb - ab * b0) / det
            if all(c0 * z0 + c1 * z1 <= b + tol for c0, c1, b in rows):
                if best is None or z0 > best[0]:
                    best = (z0, z1)
    return best


def policy_oracle(alloc: Allocator, u) -> tuple[float, float, float]:
    """(k, s, U1') of the stated policy by vertex enumeration: roll/pitch scale k, yaw fraction s, collective.

    Motor i: F_i = p1_i t + k w_i + s d_i with p = pinv(Lambda), w = p[:, 1:3] (U2, U3), d = p[:, 3] U4.
    """
    p = np.linalg.pinv(np.asarray(alloc.effectiveness))
    fmax = alloc.thrust_max_n
    p1 = p[:, 0]
    w = p[:, 1:3] @ np.array(u[1:3])
    d = p[:, 3] * u[3]
    tol = 1e-12 * fmax

    def box(z0_coef: np.ndarray, const: np.ndarray) -> list[tuple[float, float, float]]:
        # 0 <= z0_coef z0 + p1 t + const <= fmax, 0 <= z0 <= 1, in variables (z0, t)
        rows = []
        for c, p1i, k in zip(z0_coef, p1, const):
            rows.append((c, p1i, fmax - k))
            rows.append((-c, -p1i, k))
        return rows + [(1.0, 0.0, 1.0), (-1.0, 0.0, 0.0)]

    k = 1.0
    best = _polygon_max(box(d, w), tol)  # roll/pitch kept, maximise yaw s
    if best is None:
        best_k = _polygon_max(box(w, np.zeros_like(w)), tol)  # maximise k with no yaw
        assert best_k is not None
        k = best_k[0]
        best = _polygon_max(box(d, k * w), tol)
        assert best is not None
    s = max(best[0], 0.0)
    g = k * w + s * d
    lo = np.max(-g / p1)
    hi = np.min((fmax - g) / p1)
    return k, s, float(np.clip(u[0], lo, max(lo, hi)))


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_desaturation_policy_matches_vertex_enumeration_oracle(data) -> None:
    """GIVEN infeasible U on a random geometry WHEN allocated THEN the result is the stated policy, computed
    here independently by vertex enumeration of the 2-D feasible polygons: roll/pitch kept if any yaw in
    [0, U4] lets them fit (else scaled by the largest common factor that fits with no yaw), yaw the largest
    fraction of U4 that then fits, collective the nearest feasible value to U1."""
    alloc, motors = data.draw(allocators())
    u = data.draw(_u_strategy(10.0))
    res = alloc.allocate(*u)
    assume(res.saturated)
    k, s, u1_ok = policy_oracle(alloc, u)
    a1, a2, a3, a4 = res.achieved
    scale = 1e-6 * max(1.0, abs(u[1]), abs(u[2]), abs(u[3]))
    assert a2 == pytest.approx(k * u[1], abs=scale)
    assert a3 == pytest.approx(k * u[2], abs=scale)
    assert a4 == pytest.approx(s * u[3], abs=scale)
    assert a1 == pytest.approx(u1_ok, abs=1e-6 * max(1.0, abs(u1_ok)))
    # readable consequences: yaw keeps its sign and is never amplified; roll/pitch never amplified
    assert a4 * u[3] >= -scale and abs(a4) <= abs(u[3]) + scale
    assert math.hypot(a2, a3) <= math.hypot(u[1], u[2]) + scale


@settings(max_examples=300, deadline=None)
@given(data=st.data(), u=st.tuples(*[st.floats(allow_nan=False, allow_infinity=False)] * 4))
def test_finite_and_within_limits_for_any_finite_input(data, u) -> None:
    """GIVEN any finite U, however huge or negative WHEN allocated THEN thrusts and achieved are finite,
    thrusts within [0, Fmax]."""
    alloc, _ = data.draw(allocators())
    res = alloc.allocate(*u)
    f = np.array(res.thrust_n)
    assert np.all(np.isfinite(f)) and np.all(np.isfinite(res.achieved))
    assert np.all(f >= 0.0) and np.all(f <= alloc.thrust_max_n)


def test_nan_input_gives_safe_flagged_output() -> None:
    """GIVEN a NaN component (a diverged controller) WHEN allocated THEN it is treated as 0 and flagged."""
    alloc = make(quad_x())
    res = alloc.allocate(9.81, float("nan"), 0.0, 0.0)
    assert all(math.isfinite(f) and 0.0 <= f <= FMAX for f in res.thrust_n)
    assert res.saturated and res.saturated_axes[1]
    assert res.achieved[1] == pytest.approx(0.0, abs=1e-9)
    assert res.achieved[0] == pytest.approx(9.81, abs=1e-9)


def test_negative_collective_gives_zero_thrust() -> None:
    """GIVEN U1 < 0 and no torque WHEN allocated THEN all motors at 0 N (they cannot pull), U1 flagged."""
    alloc = make(quad_x())
    res = alloc.allocate(-5.0, 0.0, 0.0, 0.0)
    assert res.thrust_n == (0.0, 0.0, 0.0, 0.0)
    assert res.saturated_axes == (True, False, False, False)


# ---------------------------------------------------------------- desaturation examples


def test_roll_kept_exactly_while_yaw_and_thrust_reduced() -> None:
    """GIVEN a quad X near full collective with a moderate roll and a huge yaw demand
    WHEN allocated THEN roll is achieved exactly, pitch stays 0, yaw is reduced (same sign), U1 lowered."""
    alloc = make(quad_x())
    u1_max = 4 * FMAX / MASS
    u = (0.95 * u1_max, 20.0, 0.0, 200.0)  # roll alone fits: max is 2 (arm/sqrt 2) Fmax / Ixx = 38.7
    assert not np.all((pinv_thrust(alloc, u) >= 0) & (pinv_thrust(alloc, u) <= FMAX))  # really infeasible
    res = alloc.allocate(*u)
    a1, a2, a3, a4 = res.achieved
    assert a2 == pytest.approx(20.0, abs=1e-9)
    assert a3 == pytest.approx(0.0, abs=1e-9)
    assert 0.0 < a4 < 200.0
    assert a1 < u[0]
    assert res.saturated_axes == (True, False, False, True)
    # yaw is the largest that fits: one motor at 0 and one at Fmax
    assert min(res.thrust_n) == pytest.approx(0.0, abs=1e-9)
    assert max(res.thrust_n) == pytest.approx(FMAX, abs=1e-9)


def test_hexa_uses_yaw_to_keep_a_roll_that_alone_does_not_fit() -> None:
    """GIVEN a hexa X and a roll demand 15 % beyond what roll alone can reach, with a large yaw demand of
    the sign that narrows the thrust spread WHEN allocated THEN the roll is achieved exactly (policy 2)
    and the yaw is cut to a fraction in (0, 1), instead of scaling the roll (policy 3)."""
    alloc = make(hexa_x())
    lo, hi = 0.0, 1000.0  # bisection for the largest roll that fits with no yaw
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if feasible_with_some_collective(alloc, mid, 0.0, 0.0) else (lo, mid)
    u2 = 1.15 * lo
    assert not feasible_with_some_collective(alloc, u2, 0.0, 0.0)
    helping = [y for y in (-50.0, 50.0) if any(
        feasible_with_some_collective(alloc, u2, 0.0, f * y) for f in np.linspace(0.0, 1.0, 101))]
    assert len(helping) == 1
    u4 = helping[0]
    assert not feasible_with_some_collective(alloc, u2, 0.0, u4)
    res = alloc.allocate(9.81, u2, 0.0, u4)
    assert res.achieved[1] == pytest.approx(u2, abs=1e-9)
    assert res.achieved[2] == pytest.approx(0.0, abs=1e-9)
    assert 0.0 < res.achieved[3] / u4 < 1.0
    assert res.saturated_axes[1:] == (False, False, True)


def test_collective_raised_to_keep_roll_at_zero_thrust() -> None:
    """GIVEN U1 = 0 but a roll demand WHEN allocated THEN U1 is raised just enough that the roll is met."""
    alloc = make(quad_x())
    res = alloc.allocate(0.0, 30.0, 0.0, 0.0)
    assert res.achieved[1] == pytest.approx(30.0, abs=1e-9)
    assert res.achieved[0] > 0.0
    assert min(res.thrust_n) == pytest.approx(0.0, abs=1e-12)
    assert res.saturated_axes == (True, False, False, False)


def test_roll_pitch_scaled_along_their_direction_when_alone_too_large() -> None:
    """GIVEN a roll/pitch demand beyond the motors' torque WHEN allocated THEN (U2, U3) keep their direction,
    their magnitude is the largest that fits (a motor at 0 and one at Fmax), roll and pitch are flagged."""
    alloc = make(quad_plus())
    u = (9.81, 300.0, -150.0, 5.0)
    res = alloc.allocate(*u)
    _, a2, a3, a4 = res.achieved
    k = a2 / 300.0
    assert 0.0 < k < 1.0
    assert a3 == pytest.approx(-150.0 * k, rel=1e-9)
    assert res.saturated_axes[1] and res.saturated_axes[2]
    assert min(res.thrust_n) == pytest.approx(0.0, abs=1e-9)
    assert max(res.thrust_n) == pytest.approx(FMAX, abs=1e-9)
    assert not feasible_with_some_collective(alloc, 1.01 * a2, 1.01 * a3, 0.0)


# ---------------------------------------------------------------- signs in FLU


@pytest.mark.parametrize("kind", sorted(GEOMETRIES))
def test_axis_signs_flu(kind: str) -> None:
    """GIVEN hover WHEN +U2, +U3 or +U4 is added THEN left (y > 0), rear (x < 0) or CW (spin -1) motors
    speed up and the opposite ones slow down; motors on the axis itself are unchanged."""
    motors = GEOMETRIES[kind]()
    alloc = make(motors)
    hover = np.array(alloc.allocate(9.81, 0.0, 0.0, 0.0).thrust_n)
    roll = np.array(alloc.allocate(9.81, 5.0, 0.0, 0.0).thrust_n) - hover
    pitch = np.array(alloc.allocate(9.81, 0.0, 5.0, 0.0).thrust_n) - hover
    yaw = np.array(alloc.allocate(9.81, 0.0, 0.0, 2.0).thrust_n) - hover
    for i, mg in enumerate(motors):
        x, y = mg.position_m
        for delta, coord in ((roll[i], y), (pitch[i], -x)):
            if abs(coord) < 1e-9:
                assert delta == pytest.approx(0.0, abs=1e-9)
            else:
                assert np.sign(delta) == np.sign(coord)
        assert np.sign(yaw[i]) == -mg.spin


# ---------------------------------------------------------------- rank and bad geometry


def test_rank_four_for_standard_frames() -> None:
    """GIVEN quad X, quad + and hexa X WHEN the rank of (3a) is computed THEN it is 4."""
    for kind, fn in GEOMETRIES.items():
        assert effectiveness_rank(fn()) == 4, kind


@pytest.mark.parametrize(
    "motors, rank",
    [
        # all on the x axis: no roll authority
        ([MotorGeometry((x, 0.0), s) for x, s in ((0.3, 1), (0.1, -1), (-0.1, 1), (-0.3, -1))], 3),
        # quad X with every rotor CCW: yaw row is proportional to the thrust row
        ([MotorGeometry(mg.position_m, 1) for mg in quad_x()], 3),
    ],
)
def test_rank_deficient_geometry_rejected(motors: list[MotorGeometry], rank: int) -> None:
    """GIVEN a geometry with rank(Lambda) < 4 WHEN building the allocator THEN ValueError (3b needs
    Lambda Lambda^T invertible)."""
    assert effectiveness_rank(motors) == rank
    with pytest.raises(ValueError, match="rank"):
        make(motors)


def test_geometry_that_cannot_hover_torque_free_rejected() -> None:
    """GIVEN a quad X with three CCW rotors (rank 4, but pure thrust needs a negative motor thrust)
    WHEN building the allocator THEN ValueError."""
    motors = quad_x()
    motors[2] = MotorGeometry(motors[2].position_m, 1)
    assert effectiveness_rank(motors) == 4
    with pytest.raises(ValueError, match="collective"):
        make(motors)


@pytest.mark.parametrize(
    "motors, kw",
    [
        (quad_x()[:3], {}),
        ([MotorGeometry(mg.position_m, 2) for mg in quad_x()], {}),
        (quad_x(), {"mass_kg": 0.0}),
        (quad_x(), {"inertia_kgm2": (0.05, -0.05, 0.09)}),
        (quad_x(), {"yaw_moment_m": 0.0}),
        (quad_x(), {"thrust_max_n": 0.0}),
    ],
)
def test_bad_parameters_rejected(motors: list[MotorGeometry], kw: dict) -> None:
    """GIVEN fewer than 4 motors, a bad spin or a non-positive physical constant THEN ValueError."""
    with pytest.raises(ValueError):
        make(motors, **kw)
