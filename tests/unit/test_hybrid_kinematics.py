"""Tests of the hybrid robot kinematics: IK/FK round trips, failures, Jacobians, error helpers, studies."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from hilgate.errors import KinematicsError
from hilgate.machines.hybrid.description import PLATFORM_TYPES, Pose, load_description
from hilgate.machines.hybrid.kinematics import (
    HybridKinematics,
    euler_zyx,
    orientation_angle,
    orientation_error,
    rotation_about,
    rotation_zyx,
)
from hilgate.machines.hybrid.studies import kinematics_bench, noise_study

CONFIG = Path(__file__).resolve().parents[2] / "config" / "robots" / "hybrid.toml"


@pytest.fixture(scope="module")
def desc():
    return load_description(CONFIG)


@pytest.fixture(scope="module", params=PLATFORM_TYPES)
def kin(request, desc):
    return HybridKinematics(desc, request.param)


def _pose_error(a: Pose, b: Pose) -> tuple[float, float, float]:
    return (float(np.max(np.abs(a.p - b.p))), orientation_angle(a.Q, b.Q), float(np.max(np.abs(a.r - b.r))))


def _finite(pose: Pose) -> bool:
    return bool(np.all(np.isfinite(pose.p)) and np.all(np.isfinite(pose.Q)) and np.all(np.isfinite(pose.r)))


def _random_rotation(rng: np.random.Generator, angle: float) -> np.ndarray:
    axis = rng.normal(size=3)
    return rotation_about(axis / np.linalg.norm(axis), angle)


# ------------------------------------------------------------------ round trips
def test_ik_then_fk_on_1000_poses_covering_the_workspace(kin):
    rng = np.random.default_rng(2021)
    ws = kin.desc.workspace
    tilts, torsions, radii, heights, reds = [], [], [], [], []
    worst = (0.0, 0.0, 0.0)
    for _ in range(1000):
        pose, theta = kin.sample_pose(rng)
        # previous solution of a trajectory: 0.5 mm and 5 mrad away, redundancy slightly off
        span = kin.redundancy_limits[1] - kin.redundancy_limits[0]
        guess = Pose(pose.p + rng.uniform(-5e-4, 5e-4, 3), _random_rotation(rng, 5e-3) @ pose.Q,
                     pose.r + rng.uniform(-1e-3, 1e-3, 3) * span)
        res = kin.forward(theta, guess)
        assert res.ok, res.reason
        assert res.residual <= kin.desc.fk.tolerance
        assert 1 <= res.iterations <= kin.desc.fk.max_iterations
        err = _pose_error(res.pose, pose)
        worst = tuple(max(w, e) for w, e in zip(worst, err, strict=True))  # type: ignore[assignment]
        tilts.append(math.degrees(math.acos(min(1.0, pose.Q[2, 2]))))
        torsions.append(math.degrees(math.atan2(pose.Q[1, 0] - pose.Q[0, 1], pose.Q[0, 0] + pose.Q[1, 1])))
        radii.append(math.hypot(*(pose.p[:2] - np.array(ws.center_m[:2]))))
        heights.append(pose.p[2] - ws.center_m[2])
        reds.extend(pose.r)
    assert worst[0] <= 1e-9 and worst[1] <= 1e-9 and worst[2] <= 1e-9, worst
    # the samples do cover the workspace
    assert max(tilts) >= 0.9 * ws.tilt_max_deg
    assert max(radii) >= 0.9 * ws.horizontal_radius_m
    assert min(heights) <= -0.9 * ws.vertical_half_range_m and max(heights) >= 0.9 * ws.vertical_half_range_m
    assert max(np.abs(torsions)) >= 0.8 * ws.torsion_max_deg
    lo, hi = kin.redundancy_limits
    assert min(reds) <= lo + 0.05 * (hi - lo) and max(reds) >= hi - 0.05 * (hi - lo)


def test_fk_result_satisfies_table2_constraints(kin):
    rng = np.random.default_rng(7)
    for _ in range(50):
        pose, theta = kin.sample_pose(rng)
        res = kin.forward(theta, kin.desc.home_pose(kin.platform))
        assert res.ok, res.reason
        assert np.max(np.abs(kin.constraint_residuals(theta, res.pose))) <= 1e-12
        # the constraints do discriminate: a pose 1 mm off violates them
        off = Pose(res.pose.p + np.array([1e-3, 0.0, 0.0]), res.pose.Q, res.pose.r)
        assert np.max(np.abs(kin.constraint_residuals(theta, off))) > 1e-6


def test_home_pose_round_trip_and_geometry(kin, desc):
    home = desc.home_pose(kin.platform)
    theta = kin.inverse(home)
    assert kin.within_joint_limits(theta)
    s = kin.tips(theta)
    np.testing.assert_allclose(s, kin.platform_tips(home), atol=1e-12)
    # eq. (1): q_z is the normal of the plane of the tips
    qz = np.cross(s[0] - s[1], s[0] - s[2])
    np.testing.assert_allclose(qz / np.linalg.norm(qz), home.Q[:, 2], atol=1e-12)
    if kin.platform != "pa1":
        # the parallelograms are square at home for the prismatic platforms (tips on the leg azimuths)
        np.testing.assert_allclose(theta.reshape(3, 3), [[0.0, math.pi / 2, 0.0]] * 3, atol=1e-12)


# ---------------------------------------------------------------- poor guesses
def test_fk_from_poor_guesses_is_right_or_reports_failure(kin, desc):
    rng = np.random.default_rng(11)
    right = 0
    trials = 0
    for _ in range(300):
        pose, theta = kin.sample_pose(rng)
        bad_rotation = rotation_about(pose.Q[:, 2], rng.uniform(-math.pi, math.pi)) @ pose.Q
        for guess in (desc.home_pose(kin.platform),
                      Pose(pose.p + rng.normal(0.0, 0.05, 3), bad_rotation, pose.r),
                      Pose(pose.p, _random_rotation(rng, 1.2) @ pose.Q, np.full(3, kin.redundancy_neutral))):
            trials += 1
            res = kin.forward(theta, guess)
            assert np.all(np.isfinite(res.pose.p)) and np.all(np.isfinite(res.pose.Q))
            if res.ok:
                assert max(_pose_error(res.pose, pose)) <= 1e-9, "a wrong answer was reported as ok"
                right += 1
            else:
                assert res.reason
    assert right >= 0.95 * trials  # and it does converge from poor guesses, not just refuse


def test_other_assembly_modes_are_out_of_the_accepted_range(desc):
    # the planar problem has other solutions (assembly modes); each has a redundant parameter far outside
    # its limits, which is how `forward` refuses them
    for kind in PLATFORM_TYPES:
        kin = HybridKinematics(desc, kind)
        pose = desc.home_pose(kind)
        sig = [(float(x), float(y)) for x, y, _ in kin.platform_tips_local(pose.r)]
        lo, hi = kin._r_accept
        others = 0
        rng = np.random.default_rng(0)
        kin._r_accept = (-1e9, 1e9)  # let Newton return every solution of the constraints
        try:
            for _ in range(100):
                cx, cy, phi, why, _, _, r = kin._newton(rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1),
                                                        rng.uniform(-3.1, 3.1), sig)
                if why is not None or max(abs(cx), abs(cy), abs(math.remainder(phi, 2 * math.pi))) < 1e-9:
                    continue
                others += 1
                assert not all(lo <= x <= hi for x in r), (kind, cx, cy, phi, r)
        finally:
            kin._r_accept = (lo, hi)
        assert others > 0, kind


# -------------------------------------------------------------------- failures
@pytest.mark.parametrize("theta", [np.full(9, np.nan),
                                   np.array([0.0, 1.5, 0.0, np.inf, 1.5, 0.0, 0.0, 1.5, 0.0]),
                                   np.zeros(8), "not angles"])
def test_fk_bad_input_fails_without_raising(desc, theta):
    kin = HybridKinematics(desc, "pa3")
    res = kin.forward(theta, desc.home_pose("pa3"))  # type: ignore[arg-type]
    assert not res.ok and "finite" in res.reason
    assert _finite(res.pose)


def test_fk_with_nan_guess_returns_finite_pose(desc):
    kin = HybridKinematics(desc, "pa1")
    pose = desc.home_pose("pa1")
    theta = kin.inverse(pose)
    nan_guess = Pose(np.full(3, np.nan), np.full((3, 3), np.nan), np.full(3, np.nan))
    res = kin.forward(theta, nan_guess)
    assert not res.ok and res.reason
    assert np.all(np.isfinite(res.pose.p)) and np.all(np.isfinite(res.pose.Q))
    swapped = kin.forward(theta[::-1].copy(), pose)  # joints of the wrong legs: must not raise or give NaN
    assert np.all(np.isfinite(swapped.pose.p)) and np.isfinite(swapped.residual)


@pytest.mark.parametrize("guess", [None, "pose", Pose(np.zeros(3), np.eye(2), np.zeros(3)),
                                   Pose(np.zeros(3), np.eye(3), np.zeros(2))])
def test_fk_malformed_guess_fails_without_raising(desc, guess):
    kin = HybridKinematics(desc, "pa1")
    theta = kin.inverse(desc.home_pose("pa1"))
    res = kin.forward(theta, guess)  # type: ignore[arg-type]
    assert not res.ok and res.reason
    assert _finite(res.pose) and res.pose.Q.shape == (3, 3)


def test_fk_collinear_tips_fail(desc):
    kin = HybridKinematics(desc, "pa3")
    z = 0.37
    tips = [np.array([0.08, 0.0, z]), np.array([-0.04, 0.0, z]), np.array([-0.16, 0.0, z])]
    theta = np.concatenate([kin.leg_ik(i, tips[i], check_limits=False) for i in range(3)])
    res = kin.forward(theta, desc.home_pose("pa3"))
    assert not res.ok and "collinear" in res.reason


def test_fk_near_singularity_reports_conditioning(desc):
    # PA1 with every link radial (beta = 0): the three lines of the links meet at O', K is singular
    loose = dataclasses.replace(desc, fk=dataclasses.replace(desc.fk, redundancy_margin=10.0))
    kin = HybridKinematics(loose, "pa1")
    pose = Pose(np.array([0.0, 0.0, 0.37]), np.eye(3), np.zeros(3))
    tips = kin.platform_tips(pose)
    theta = np.concatenate([kin.leg_ik(i, tips[i], check_limits=False) for i in range(3)])
    res = kin.forward(theta, pose)
    assert not res.ok
    assert "condition" in res.reason or "singular" in res.reason
    with pytest.raises(KinematicsError, match="outside its limits"):
        kin.inverse(pose)


def test_fk_iteration_cap_reports_no_convergence(desc):
    capped = dataclasses.replace(desc, fk=dataclasses.replace(desc.fk, max_iterations=1))
    kin = HybridKinematics(capped, "pa1")
    rng = np.random.default_rng(5)
    pose, theta = kin.sample_pose(rng)
    far = Pose(pose.p + 0.03, rotation_about(pose.Q[:, 2], 0.5) @ pose.Q, np.full(3, 1.2))
    res = kin.forward(theta, far)
    assert not res.ok and "no convergence in 1 iterations" in res.reason
    assert res.residual > kin.desc.fk.tolerance


def test_fk_never_reports_ok_with_large_residual(kin):
    rng = np.random.default_rng(9)
    for _ in range(200):
        theta = rng.uniform(kin.joint_limits[:, 0], kin.joint_limits[:, 1], size=(3, 3)).ravel()
        res = kin.forward(theta, kin.desc.home_pose(kin.platform))
        assert _finite(res.pose)
        if res.ok:
            assert np.max(np.abs(kin.constraint_residuals(theta, res.pose))) <= 1e-9
            lo, hi = kin._r_accept
            assert np.all((res.pose.r >= lo) & (res.pose.r <= hi))
        else:
            assert res.reason


# ------------------------------------------------------------ IK errors/limits
def test_leg_ik_out_of_reach_names_the_leg(desc):
    kin = HybridKinematics(desc, "pa1")
    with pytest.raises(KinematicsError, match="leg 2: tip out of reach"):
        kin.leg_ik(1, np.array([0.0, 0.0, 2.0]))
    with pytest.raises(KinematicsError, match="leg 1: the tip is on the vertical axis"):
        kin.leg_ik(0, np.array([0.35, 0.0, 0.4]))
    with pytest.raises(KinematicsError, match="leg 3: motor 2-3"):
        # reachable, but the proximal link would have to point below 15 deg (shoulder-level far tip)
        kin.leg_ik(2, kin.leg_fk(2, [0.0, math.radians(5.0), math.radians(-60.0)]))


def test_leg_ik_inverts_leg_fk_on_its_branch(desc):
    kin = HybridKinematics(desc, "pa2")
    rng = np.random.default_rng(4)
    lims = kin.joint_limits
    n = 0
    for _ in range(300):
        theta = rng.uniform(lims[:, 0], lims[:, 1])
        legs = desc.legs
        reach = legs.shoulder_offset_m + legs.proximal_length_m * math.cos(theta[1]) \
            + legs.distal_length_m * math.cos(theta[2])
        if not kin.within_joint_limits(np.tile(theta, 3)) or reach <= 0.0:
            continue  # leg_ik's branch: elbow up and the tip in front of the base joint's axis
        n += 1
        for leg in range(3):
            np.testing.assert_allclose(kin.leg_ik(leg, kin.leg_fk(leg, theta)), theta, atol=1e-10)
    assert n > 50


def test_inverse_refuses_bad_poses(desc):
    kin = HybridKinematics(desc, "pa3")
    home = desc.home_pose("pa3")
    with pytest.raises(KinematicsError, match="leg 2: redundant parameter d 20.000 mm outside"):
        kin.inverse(Pose(home.p, home.Q, np.array([0.0, 0.02, 0.0])))
    with pytest.raises(KinematicsError, match="not a rotation"):
        kin.inverse(Pose(home.p, 1.01 * home.Q, home.r))
    with pytest.raises(KinematicsError, match="not finite"):
        kin.inverse(Pose(np.array([0.0, np.nan, 0.3]), home.Q, home.r))
    with pytest.raises(KinematicsError, match="out of reach"):
        kin.inverse(Pose(home.p + np.array([0.0, 0.0, 0.5]), home.Q, home.r))


# ------------------------------------------------------------------ Jacobians
def test_leg_jacobian_matches_finite_differences(desc):
    kin = HybridKinematics(desc, "pa1")
    rng = np.random.default_rng(1)
    for _ in range(30):
        theta = np.array([rng.uniform(-1, 1), rng.uniform(0.5, 2.5), rng.uniform(-1.2, 0.9)])
        for leg in range(3):
            J = kin.leg_jacobian(leg, theta)
            num = np.empty((3, 3))
            for j in range(3):
                d = np.zeros(3)
                d[j] = 1e-6
                num[:, j] = (kin.leg_fk(leg, theta + d) - kin.leg_fk(leg, theta - d)) / 2e-6
            np.testing.assert_allclose(J, num, atol=1e-8)


def _advance(pose: Pose, p_dot: np.ndarray, omega: np.ndarray, r_dot: np.ndarray, h: float) -> Pose:
    w = np.linalg.norm(omega)
    R = rotation_about(omega / w, float(w) * h) if w > 0 else np.eye(3)
    return Pose(pose.p + h * p_dot, R @ pose.Q, pose.r + h * r_dot)


def test_platform_jacobian_and_velocity_mapping(kin):
    rng = np.random.default_rng(6)
    scale = kin.redundancy_limits[1] - kin.redundancy_limits[0]
    for _ in range(30):
        pose, theta = kin.sample_pose(rng)
        p_dot, omega, r_dot = rng.normal(size=3) * 0.2, rng.normal(size=3), rng.normal(size=3) * scale
        h = 1e-6
        s_dot_fd = (kin.platform_tips(_advance(pose, p_dot, omega, r_dot, h))
                    - kin.platform_tips(_advance(pose, p_dot, omega, r_dot, -h))) / (2 * h)
        s_dot = kin.tip_velocities(pose, p_dot, omega, r_dot)
        np.testing.assert_allclose(s_dot, s_dot_fd, atol=1e-7)
        jp = kin.platform_jacobian(pose)
        # eq. (6): K [p_dot; omega] = [u_i . s_i_dot, w_i . s_i_dot]
        rhs = np.ravel(np.column_stack([np.sum(jp.u * s_dot, 1), np.sum(jp.w * s_dot, 1)]))
        np.testing.assert_allclose(jp.K @ np.concatenate([p_dot, omega]), rhs, atol=1e-9)
        # frames of Fig. 3: orthonormal, w_i = q_z; the redundant joint moves S_i along v_i only
        for i in range(3):
            F = np.column_stack([jp.u[i], jp.v[i], jp.w[i]])
            np.testing.assert_allclose(F.T @ F, np.eye(3), atol=1e-12)
            np.testing.assert_allclose(np.cross(jp.redundancy_direction[i], jp.v[i]), 0.0, atol=1e-12)
        np.testing.assert_allclose(jp.w, np.tile(pose.Q[:, 2], (3, 1)), atol=1e-15)
        assert np.linalg.cond(jp.K) < 1e3
        # and back: tip velocities -> twist and redundancy rates
        pd, om, rd = kin.platform_velocity(pose, s_dot, jp)
        np.testing.assert_allclose(pd, p_dot, atol=1e-9)
        np.testing.assert_allclose(om, omega, atol=1e-9)
        np.testing.assert_allclose(rd, r_dot, atol=1e-9 * max(1.0, scale))
        # joint rates: J_i theta_i_dot = s_i_dot, compared with differences of the inverse kinematics
        th_dot = kin.joint_velocities(theta, pose, p_dot, omega, r_dot)
        h = 1e-7
        lo, hi = kin.redundancy_limits
        plus, minus = _advance(pose, p_dot, omega, r_dot, h), _advance(pose, p_dot, omega, r_dot, -h)
        if np.all((plus.r > lo) & (plus.r < hi) & (minus.r > lo) & (minus.r < hi)):
            fd = (kin.inverse(plus, check_singularity=False)
                  - kin.inverse(minus, check_singularity=False)) / (2 * h)
            np.testing.assert_allclose(th_dot, fd, rtol=1e-5, atol=1e-5)


def test_statics_through_K_transpose_do_virtual_work(kin):
    # eq. (8): a wrench [f; tau] on the platform equals K^T of the u, w components of the forces at S_i
    rng = np.random.default_rng(8)
    pose, _ = kin.sample_pose(rng)
    jp = kin.platform_jacobian(pose)
    comps = rng.normal(size=6)
    wrench = jp.K.T @ comps
    forces = [comps[2 * i] * jp.u[i] + comps[2 * i + 1] * jp.w[i] for i in range(3)]
    np.testing.assert_allclose(wrench[:3], sum(forces), atol=1e-12)
    moment = sum(np.cross(jp.lever[i], forces[i]) for i in range(3))
    np.testing.assert_allclose(wrench[3:], moment, atol=1e-12)
    for i in range(3):
        assert abs(jp.v[i] @ forces[i]) < 1e-12  # eq. (10)


def test_fk_is_consistent_with_the_velocity_mapping(kin):
    rng = np.random.default_rng(12)
    pose, theta = kin.sample_pose(rng)
    th_dot = rng.normal(size=9)
    h = 1e-6
    a = kin.forward(theta + h * th_dot, pose).pose
    b = kin.forward(theta - h * th_dot, pose).pose
    s_dot = kin.tip_velocities_from_joints(theta, th_dot)
    p_dot, omega, r_dot = kin.platform_velocity(pose, s_dot)
    np.testing.assert_allclose((a.p - b.p) / (2 * h), p_dot, atol=1e-6)
    np.testing.assert_allclose(orientation_error(b.Q, a.Q) / (2 * h), omega, atol=1e-5)
    np.testing.assert_allclose((a.r - b.r) / (2 * h), r_dot, atol=1e-5)


def test_platform_frames_hold_the_spherical_joints(kin):
    rng = np.random.default_rng(13)
    pose, _ = kin.sample_pose(rng)
    frames = kin.platform_frames(pose)
    s = kin.platform_tips(pose)
    np.testing.assert_allclose(frames["body"][0], pose.Q)
    for i in range(3):
        if kin.platform == "pa1":
            R, origin = frames[f"link_{i + 1}"]
            np.testing.assert_allclose(origin + kin.desc.platforms.pa1.link_lengths_m[i] * R[:, 0], s[i],
                                       atol=1e-12)
        else:
            R, origin = frames[f"slider_{i + 1}"]
            np.testing.assert_allclose(origin, s[i], atol=1e-12)
        np.testing.assert_allclose(R[:, 2], pose.Q[:, 2], atol=1e-12)


# ------------------------------------------------------------- pose helpers
def test_orientation_helpers():
    rng = np.random.default_rng(3)
    for _ in range(20):
        Q = _random_rotation(rng, rng.uniform(0, 3))
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(0.0, 3.0)
        Qd = rotation_about(axis, angle) @ Q
        assert orientation_angle(Q, Qd) == pytest.approx(angle, abs=1e-9)
        # eq. (20): e_phi is the small rotation vector from Q to Q_d
        small = rotation_about(axis, 1e-4) @ Q
        np.testing.assert_allclose(orientation_error(Q, small), 1e-4 * axis, atol=1e-11)
        # Euler ZYX round trip
        ypr = euler_zyx(Q)
        np.testing.assert_allclose(rotation_zyx(*ypr), Q, atol=1e-12)
    assert orientation_angle(np.eye(3), np.eye(3)) == 0.0


def test_sample_pose_stays_in_the_workspace(kin):
    rng = np.random.default_rng(10)
    ws = kin.desc.workspace
    lo, hi = kin.redundancy_limits
    for _ in range(200):
        pose, theta = kin.sample_pose(rng)
        d = pose.p - np.array(ws.center_m)
        assert math.hypot(d[0], d[1]) <= ws.horizontal_radius_m + 1e-12
        assert abs(d[2]) <= ws.vertical_half_range_m + 1e-12
        assert math.degrees(math.acos(min(1.0, pose.Q[2, 2]))) <= ws.tilt_max_deg + 1e-9
        assert np.all((pose.r >= lo) & (pose.r <= hi))
        assert kin.within_joint_limits(theta)
        np.testing.assert_allclose(kin.tips(theta), kin.platform_tips(pose), atol=1e-12)


# ------------------------------------------------------------------- studies
def test_noise_study(kin):
    out = noise_study(kin, 200, seed=1)
    assert set(out) >= {"position_rmse_mm", "orientation_rmse_deg", "redundancy_rmse", "redundancy_unit"}
    assert out["redundancy_unit"] == ("deg" if kin.platform == "pa1" else "mm")
    assert out["failures"] == 0 and out["samples"] == 200
    # 1 mrad of joint noise on 250 mm links: a few tenths of a millimetre and of a degree
    assert 0.02 < out["position_rmse_mm"] < 1.0
    assert 0.02 < out["orientation_rmse_deg"] < 1.0
    assert 0.0 < out["redundancy_rmse"] < 2.0
    quiet = noise_study(kin, 20, seed=1, noise_rad=0.0)
    assert quiet["position_rmse_mm"] < 1e-9 and quiet["orientation_rmse_deg"] < 1e-9
    assert quiet["redundancy_rmse"] < 1e-9


def test_kinematics_bench_reports_its_figures(desc):
    out = kinematics_bench(HybridKinematics(desc, "pa3"), 20, seed=2)
    assert {"fk_median_us", "fk_iterations_median", "ik_median_us", "fk_into_median_us"} <= set(out)
    assert out["fk_failures"] == 0 and out["fk_into_failures"] == 0
    assert 1 <= out["fk_iterations_median"] <= desc.fk.max_iterations
    assert out["fk_median_us"] > 0.0 and out["ik_median_us"] > 0.0 and out["fk_into_median_us"] > 0.0
