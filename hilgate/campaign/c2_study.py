"""Campaign layer, the C2 question of `hilgate compare`: why the static platform model (C2, eq. 19) changes so
little against the equal share of C1 (eq. 14) here, and where it would matter.

Two parts, both computed:
* the model's own difference: along the test trajectory (the desired poses) and along a C1 run's measured poses,
  C2's platform torques minus C1's, J_i^T (f_S,i - (-m g / 3)), per motor group, and the quasi-static joint
  error that difference makes through the joint loop's stiffness, M_i(theta) K_p;
* runs: C1 and C2 on variants of the robot that the model knows (the platform's centre of mass moved, a heavier
  platform: a robot description extending the shipped one, written beside the runs) or of the trajectory (tilts
  held longer), for each seed, scored as C2/C1 beside the shipped robot's and the paper's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hilgate.machines.hybrid.paper_tables import paper_figures

# The runs and their scoring (hilgate.campaign.runs, .scoring: the whole simulation) are imported by the
# functions that use them: the command line reads VARIANT_NAMES here for every command, `hilgate run` included.

SHIPPED = "shipped"
C1, C2 = "ct", "ct-static"
#: motor groups of the paper's discussion: motors 1-x (base), 2-x (proximal), 3-x (crank) of the three legs
GROUPS = {"motors 1-x": (0, 3, 6), "motors 2-x": (1, 4, 7), "motors 3-x": (2, 5, 8)}
_STRIDE = 4  # every 4th sample of the trajectory (2 ms) for the model's own difference


@dataclass(frozen=True)
class Variant:
    """A change of the robot or of the trajectory for the C2 runs. `body_mass_scale` multiplies the platform
    body's mass and inertia, `body_com_shift_m` moves its centre of mass (platform frame), both in the robot
    description, so the controllers' model and the plant have them alike; `trajectory`: [trajectory] keys."""

    name: str
    description: str
    body_mass_scale: float = 1.0
    body_com_shift_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    trajectory: dict[str, Any] = field(default_factory=dict)

    @property
    def changes_robot(self) -> bool:
        return self.body_mass_scale != 1.0 or any(self.body_com_shift_m)


VARIANTS: tuple[Variant, ...] = (
    Variant("com_high", "the platform body's centre of mass 40 mm above the plane of the spherical joints (a tall "
            "tool or gripper on it; a choice), known to the model", body_com_shift_m=(0.0, 0.0, 0.04)),
    Variant("com_low", "the platform body's centre of mass 40 mm below the plane of the spherical joints (a "
            "gripper's fingers and their drive hanging under it; a choice), known to the model",
            body_com_shift_m=(0.0, 0.0, -0.04)),
    Variant("heavy", "the platform body twice as heavy and inertial (a tool the model knows; PA1 0.31 kg, PA3 "
            "0.33 kg in all)", body_mass_scale=2.0),
    Variant("tilted", "the trajectory's tilts about x and y of 30 deg instead of 15, every hold between moves "
            "0.5 s instead of 0.15 s: the platform spends longer tilted", trajectory={"tilt_amplitude_deg": 30.0,
                                                                                 "dwell_s": 0.5}),
)
VARIANT_NAMES = tuple(v.name for v in VARIANTS)


def variant(name: str) -> Variant:
    for v in VARIANTS:
        if v.name == name:
            return v
    from hilgate.errors import ConfigError

    raise ConfigError(f"unknown C2 variant {name!r} (known: {', '.join(VARIANT_NAMES)})")


# ------------------------------------------------------------------------------------------- robot files
def _toml_value(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v))


def write_robot_file(v: Variant, out_dir: Path) -> Path:
    """A robot description extending the shipped one with the variant's platform bodies (PA1, PA3)."""
    from hilgate.campaign.runs import default_config
    from hilgate.machines.hybrid.description import load_description
    from hilgate.rig.load import load_rig

    rig = load_rig(default_config("pa1"))
    base = rig.resolve(rig.rig.robot)
    desc = load_description(base)
    lines = [f"# hilgate compare, C2 study: variant '{v.name}' of {base.name}: {v.description}",
             f"extends = {str(base)!r}".replace("'", '"'), ""]
    for platform in ("pa1", "pa3"):
        body = desc.platform(platform).body
        com = [c + d for c, d in zip(body.com_m, v.body_com_shift_m, strict=True)]
        lines += [f"[platforms.{platform}.body]", f"mass_kg = {_toml_value(body.mass_kg * v.body_mass_scale)}",
                  f"com_m = {_toml_value(com)}",
                  f"inertia_kgm2 = {_toml_value([x * v.body_mass_scale for x in body.inertia_kgm2])}", ""]
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"robot-{v.name}.toml"
    path.write_text("\n".join(lines))
    return path


def variant_overrides(v: Variant, out_dir: Path) -> dict[str, dict[str, Any]]:
    """The rig-file overrides of a variant (its robot file written into out_dir when it changes the robot)."""
    ov: dict[str, dict[str, Any]] = {}
    if v.changes_robot:
        ov["rig"] = {"robot": str(write_robot_file(v, out_dir))}
    if v.trajectory:
        ov["trajectory"] = dict(v.trajectory)
    return ov


# ------------------------------------------------------------------------------------------- the model's difference
def model_difference(platform: str, overrides: dict[str, dict[str, Any]] | None = None,
                     c1_run_dir: str | Path | None = None, duration_s: float | None = None) -> dict[str, Any]:
    """C2's platform torques minus C1's along the test trajectory of the rig (with `overrides`; its first
    `duration_s` seconds when given), and, with a C1
    run's record, along its measured poses: per motor group the RMS and max (mN m), and the quasi-static joint
    error (deg) of the difference through M_i K_p; the platform's mass, centre of mass, and the fraction of the
    trajectory tilted by more than 1 deg."""
    from hilgate.campaign.runs import default_config
    from hilgate.machines.hybrid.description import Pose
    from hilgate.machines.hybrid.dynamics import LegDynamics, PlatformDynamics
    from hilgate.machines.hybrid.machine import load_robot, sections_of
    from hilgate.machines.hybrid.trajectory import build_test_trajectory
    from hilgate.records import load_run
    from hilgate.rig.load import load_rig

    rig = load_rig(default_config(platform), overrides=overrides or {})
    desc, kin = load_robot(rig)
    sec = sections_of(rig)
    traj = build_test_trajectory(kin, sec.trajectory, rig.executive.period_s, check_it=False)
    pm = PlatformDynamics(desc, platform, kinematics=kin, redundant_links=sec.controller.redundant_links)
    legs = LegDynamics(desc)
    kp = np.tile(np.asarray(sec.controller.joint.kp_per_s2, dtype=float), 3)
    equal = pm.equal_share_tip_force()

    def along(theta: np.ndarray, poses: list[Pose]) -> tuple[np.ndarray, np.ndarray]:
        dtau = np.zeros((len(poses), 9))
        de = np.zeros((len(poses), 9))
        for k, (th, pose) in enumerate(zip(theta, poses, strict=True)):
            forces = pm.static_tip_forces(pose)
            for i in range(3):
                t3 = th[3 * i:3 * i + 3]
                d = kin.leg_jacobian(i, t3).T @ (forces[i] - equal)
                dtau[k, 3 * i:3 * i + 3] = d
                de[k, 3 * i:3 * i + 3] = np.degrees(np.linalg.solve(legs.mass_matrix(i, t3), d)) / kp[3 * i:3 * i + 3]
        return dtau, de

    def summary(dtau: np.ndarray, de: np.ndarray) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for g, idx in GROUPS.items():
            t = dtau[:, idx] * 1000.0
            out[g] = {"dtau_rms_mnm": float(np.sqrt(np.mean(t * t))), "dtau_max_mnm": float(np.abs(t).max()),
                      "static_error_rms_deg": float(np.sqrt(np.mean(de[:, idx] ** 2)))}
        out["fraction_above_5_mnm"] = float(np.mean(np.abs(dtau).max(axis=1) > 5e-3))
        return out

    n = traj.n_samples if not duration_s else min(traj.n_samples, round(duration_s / traj.period_s) + 1)
    ks = range(0, n, _STRIDE)
    ref_poses = [Pose(traj.p[k], traj.Q[k], traj.r[k]) for k in ks]
    ref = summary(*along(traj.theta[list(ks)], ref_poses))
    tilt = np.degrees(np.arccos(np.clip(traj.Q[:n, 2, 2], -1.0, 1.0)))
    result: dict[str, Any] = {"platform": platform, "mass_kg": pm.mass_kg, "com_m": pm.com_local_m.tolist(),
                              "fraction_tilted_1deg": float(np.mean(tilt > 1.0)), "reference": ref}
    if c1_run_dir is not None and (Path(c1_run_dir) / "record.bin").exists():
        rec = load_run(c1_run_dir)
        from hilgate.machines.hybrid.report import motion_rows

        sel = motion_rows(rec, n) & rec["fk_ok"].astype(bool)
        idx = np.flatnonzero(sel)[::_STRIDE]
        poses = [Pose(rec["p_est"][k], rec["Q_est"][k], rec["r_est"][k]) for k in idx]
        result["measured_c1"] = summary(*along(rec["theta"][idx], poses))
    return result


# ------------------------------------------------------------------------------------------- runs
def _group_ratio(x: list[float] | None, c1: list[float] | None, idx: tuple[int, ...]) -> float | None:
    from hilgate.campaign.scoring import ratio

    r = ratio(x, c1) if (x is not None and c1 is not None) else None
    vals = [r[i] for i in idx if r is not None and r[i] is not None]
    return float(np.mean(vals)) if vals else None


def c2_ratios(pairs: list[tuple[dict[str, Any], dict[str, Any]]]) -> dict[str, Any]:
    """C2/C1 over the seeds from (C1 run, C2 run) pairs, each pair scored on the window both completed: position,
    orientation, the mean of the three redundant parameters' ratios and of each motor group's; with C1's own
    figures and how many runs stopped early."""
    from hilgate.campaign.scoring import ratio, score_run_dir, stats

    per_seed = []
    for c1, c2 in pairs:
        if "error" in c1 or "error" in c2:
            continue
        n = min(c1["motion_extent_cycles"], c2["motion_extent_cycles"])
        f1, f2 = score_run_dir(c1["run_dir"], window_cycles=n), score_run_dir(c2["run_dir"], window_cycles=n)
        row = {"seed": c1["seed"], "window_s": n / float(c1.get("rate_hz") or 2000),
               "position_rmse_mm": ratio(f2["position_rmse_mm"], f1["position_rmse_mm"]),
               "orientation_rmse_deg": ratio(f2["orientation_rmse_deg"], f1["orientation_rmse_deg"]),
               "redundancy_rmse": _group_ratio(f2["redundancy_rmse"], f1["redundancy_rmse"], (0, 1, 2)),
               "c1_position_rmse_mm": f1["position_rmse_mm"], "c1_orientation_rmse_deg": f1["orientation_rmse_deg"],
               "c1_redundancy_rmse": f1["redundancy_rmse"], "c1_joint_rmse_deg": f1["joint_rmse_deg"],
               "stopped_early": int(bool(c1["stopped_early"])) + int(bool(c2["stopped_early"]))}
        for g, idx in GROUPS.items():
            row[g] = _group_ratio(f2["joint_rmse_deg"], f1["joint_rmse_deg"], idx)
        per_seed.append(row)
    keys = ("position_rmse_mm", "orientation_rmse_deg", "redundancy_rmse", *GROUPS, "c1_position_rmse_mm",
            "c1_orientation_rmse_deg", "window_s")
    out: dict[str, Any] = {k: stats([r[k] for r in per_seed]) for k in keys}
    out["stopped_early"] = sum(r["stopped_early"] for r in per_seed)
    out["per_seed"] = per_seed
    return out


def paper_c2_ratios(platform: str) -> dict[str, Any] | None:
    """The paper's C2/C1 of the same figures (Tables 4-9)."""
    c1, c2 = paper_figures(platform, C1), paper_figures(platform, C2)
    if c1 is None or c2 is None:
        return None
    out: dict[str, Any] = {"position_rmse_mm": c2["position_rmse_mm"] / c1["position_rmse_mm"],
                           "orientation_rmse_deg": c2["orientation_rmse_deg"] / c1["orientation_rmse_deg"],
                           "redundancy_rmse": _group_ratio(c2["redundancy_rmse"], c1["redundancy_rmse"], (0, 1, 2))}
    for g, idx in GROUPS.items():
        out[g] = _group_ratio(c2["joint_rmse_deg"], c1["joint_rmse_deg"], idx)
    return out


def run_c2_study(*, out_dir: Path, seeds: tuple[int, ...], duration_s: float | None, variants: tuple[str, ...],
                 shipped_runs: list[dict[str, Any]], platforms: tuple[str, ...] = ("pa1", "pa3"),
                 overrides: dict[str, dict[str, Any]] | None = None, report: Any = None,
                 workers: int | None = None, scheduler: str | None = None) -> dict[str, Any]:
    """The C2 study: the model's difference for the shipped robot and each variant, C1 and C2 runs of each
    variant (every platform and seed), and C2/C1 of each beside the shipped runs' (`shipped_runs`: the
    comparison's, with their records) and the paper's. `overrides`: of every run's rig, beneath the variants'."""
    from hilgate.campaign.runs import run_all, run_spec
    from hilgate.configio import merge_tables

    out_dir = Path(out_dir)
    chosen = [variant(n) for n in variants]
    specs = []
    common = overrides or {}
    own = {v.name: variant_overrides(v, out_dir) for v in chosen}
    for v in chosen:
        for platform in platforms:
            for controller in (C1, C2):
                for seed in seeds:
                    key = f"c2-{v.name}-{platform}-{controller}-seed{seed}"
                    specs.append(run_spec(key=key, platform=platform, controller=controller, seed=seed,
                                          out_dir=out_dir / key, duration_s=duration_s,
                                          overrides=merge_tables(common, own[v.name]),
                                          variant=v.name))
    runs = run_all(specs, report=report, workers=workers, scheduler=scheduler)
    cases = [(SHIPPED, [r for r in shipped_runs if r.get("controller") in (C1, C2)])]
    cases += [(v.name, [r for r in runs if r.get("variant") == v.name]) for v in chosen]
    result: dict[str, Any] = {"variants": [{"name": SHIPPED, "description": "the robot and trajectory as shipped"}]
                              + [{"name": v.name, "description": v.description, "overrides": own[v.name]}
                                 for v in chosen],
                              "ratios": {}, "model_difference": {}, "paper": {p: paper_c2_ratios(p) for p in platforms}}
    for name, rs in cases:
        for platform in platforms:
            by = {(r["controller"], r["seed"]): r for r in rs if r.get("platform") == platform}
            pairs = [(by[(C1, s)], by[(C2, s)]) for s in seeds if (C1, s) in by and (C2, s) in by]
            result["ratios"].setdefault(name, {})[platform] = c2_ratios(pairs)
            c1_dir = pairs[0][0].get("run_dir") if pairs else None
            ov = merge_tables(common, own.get(name, {}))
            diff = model_difference(platform, ov, c1_dir, duration_s)
            result["model_difference"].setdefault(name, {})[platform] = diff
    result["runs"] = [{k: r.get(k) for k in ("key", "variant", "platform", "controller", "seed", "run_dir",
                                               "position_rmse_mm", "orientation_rmse_deg", "redundancy_rmse",
                                               "joint_rmse_deg", "stopped_early", "motion_extent_cycles", "error")}
                      | {"faults": [f.get("cause") for f in r.get("faults", [])]} for r in runs]
    return result
