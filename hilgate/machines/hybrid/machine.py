"""The hybrid robot of seed 001 as a machine plug-in (gateway half): its rig sections, checks, task, guards
and figures. Imports no simulation code (the plant is `hilgate.machines.hybrid.far_side`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hilgate.configio import from_table
from hilgate.errors import ConfigError
from hilgate.machines.base import ExecutiveOptions, MachineSections
from hilgate.machines.base import sections_of as machine_sections
from hilgate.machines.hybrid.controller_config import CONTROLLER_KINDS, load_controller_config
from hilgate.machines.hybrid.description import HybridDescription, load_description
from hilgate.machines.hybrid.guards import WorkspaceGuard
from hilgate.machines.hybrid.kinematics import HybridKinematics
from hilgate.machines.hybrid.plant_config import plant_config_from_table
from hilgate.machines.hybrid.report import figures, plot_run, print_results
from hilgate.machines.hybrid.task import HybridMotionTask, task_config_from_rig
from hilgate.machines.hybrid.trajectory import TrajectoryConfig, sampled_test_trajectory

if TYPE_CHECKING:
    from hilgate.config import Rig
    from hilgate.executive import Fieldbus

N_MOTORS = 9


KIND = "hybrid"


def sections_of(rig: Rig) -> MachineSections:
    """The typed machine sections of a loaded hybrid rig: controller (ControllerConfig), trajectory
    (TrajectoryConfig), plant (PlantConfig); ConfigError for another kind."""
    return machine_sections(rig, KIND)


def load_robot(rig: Rig) -> tuple[HybridDescription, HybridKinematics]:
    """The robot description named by the rig and its kinematics for the rig's platform."""
    desc = load_description(rig.resolve(rig.rig.robot))
    return desc, HybridKinematics(desc, rig.rig.platform)


class HybridMachine:
    """The (6+3)-dof hybrid robot: nine CiA-402 axes, platform PA1, PA2 or PA3, controllers C0-C3."""

    kind = KIND
    controllers: tuple[str, ...] = tuple(CONTROLLER_KINDS)
    platforms: tuple[str, ...] = ("pa1", "pa2", "pa3")

    def sections(self, tables: dict[str, Any], *, source: str) -> MachineSections:
        return MachineSections(
            kind=KIND,
            controller=load_controller_config(tables.get("controller", {}), source=source),
            trajectory=from_table(TrajectoryConfig, tables.get("trajectory", {}), source=source, key="trajectory"),
            plant=plant_config_from_table(tables.get("plant", {}), source=source))

    def check(self, rig: Rig) -> None:
        if len(rig.axes) != N_MOTORS:
            raise ConfigError(f"{rig.path}: the hybrid robot has {N_MOTORS} motors, the rig lists {len(rig.axes)} "
                              "[[axis]]")
        if rig.encoders:
            raise ConfigError(f"{rig.path}: the hybrid robot has no encoder nodes; remove the {len(rig.encoders)} "
                              "[[encoder]] table(s)")
        desc, _kin = load_robot(rig)
        peak = desc.motors.peak_torque_nm
        for a in rig.axes:
            permille = rig.axis_value(a, "max_torque_permille")
            rated = rig.axis_value(a, "rated_torque_mnm")
            limit_nm = permille * rated / 1e6
            if limit_nm > peak + 1e-9:
                where = "axis" if a.max_torque_permille is not None else "drive_defaults"
                raise ConfigError(f"{rig.path}: axis '{a.name}': {where}.max_torque_permille (={permille}) x "
                                  f"rated_torque_mnm (={rated}) = {limit_nm:.3f} N·m is above the motor's peak "
                                  f"torque {peak} N·m (robot description)")

    def describe(self, rig: Rig) -> str:
        return (f"rig '{rig.rig.name}', platform {rig.rig.platform}, {len(rig.axes)} axes on {len(rig.buses)} "
                f"buses, {rig.executive.rate_hz} Hz, digest {rig.digest()}")

    def build_task(self, rig: Rig, fieldbus: Fieldbus) -> HybridMotionTask:
        sec = sections_of(rig)
        desc, kin = load_robot(rig)
        config = task_config_from_rig(rig)
        period_s = rig.executive.period_s
        return HybridMotionTask(desc=desc, kin=kin, config=config, period_s=period_s,
                                duration_s=rig.executive.duration_s,
                                trajectory=sampled_test_trajectory(desc, rig.rig.platform, sec.trajectory, period_s))

    def executive_options(self, rig: Rig, task: Any) -> ExecutiveOptions:
        desc = task.desc
        guard = WorkspaceGuard(task, desc.platform(rig.rig.platform).redundancy_limits(),
                               period_s=rig.executive.period_s, reaction_s=rig.executive.limit_reaction_s)
        return ExecutiveOptions(position_limits_rad=np.stack([desc.legs.limits_rad()] * 3).reshape(N_MOTORS, 2),
                                guards=[guard])

    def record_header(self, rig: Rig, task: Any) -> dict[str, Any]:
        return {"rig": rig.rig.name, "kind": self.kind, "platform": rig.rig.platform,
                "controller": task.controller_kind, "robot": str(rig.resolve(rig.rig.robot)),
                "torque_limit_nm": float(task.torque_limit_nm)}

    def summarize(self, rec: Any, rig: Rig, task: Any) -> dict[str, Any]:
        return figures(rec, platform=rig.rig.platform, task=task)

    def print_summary(self, summary: dict[str, Any]) -> None:
        print_results(summary)

    def plot(self, out_dir: Path, summary: dict[str, Any]) -> list[Path]:
        return plot_run(out_dir, summary)


MACHINE = HybridMachine()
