"""Robot model layer, description: the (6+3)-dof hybrid robot's geometry, masses and motors as frozen data.

It must not compute kinematics or dynamics, open a bus or read a clock: it declares the parameters (with
units and ranges), loads them strictly from config/robots/hybrid.toml, and derives only constant
quantities (base points, joint vectors in the platform frame). Every length and inertia in the TOML file
is a design choice (seed 001 gives the masses of a leg and of the PA1/PA3 platforms, nothing else).

Frames and conventions (shared by kinematics, dynamics and the plant; z up, gravity along -z):

* Base frame O_xyz on the floor, z up. Leg i (i = 1, 2, 3) stands at the base point
  A_i = base_radius_m (cos psi_i, sin psi_i, 0), psi_i = base_azimuths_deg[i-1].
* Motor i-1 turns the base link about the vertical through A_i by theta1. The base link frame has its
  origin at A_i, z up, and x along the leg plane's direction
  e = -(cos(psi_i + theta1), sin(psi_i + theta1), 0)
  (theta1 = 0: the leg plane points at the base centre); y = z x x.
* The shoulder point is (shoulder_offset_m, 0, shoulder_height_m) in the base link frame. Both shoulder
  joints turn about -y of the base link frame, so that a positive angle lifts a link whose x points along e.
* Proximal link (motor i-2): frame at the shoulder, x along the link, absolute angle theta2 from the
  horizontal; length proximal_length_m, from the shoulder to the elbow.
* Crank (motor i-3): frame at the shoulder, x along the crank, absolute angle theta3 + pi (it points back
  from the shoulder); length crank_length_m.
* Coupler: frame at the crank tip, x parallel to the proximal link (absolute angle theta2); length equal
  to proximal_length_m; its far end is pinned to the distal link's rear extension.
* Distal link: frame at the elbow, x along the link, absolute angle theta3 from the horizontal (set by the
  crank through the parallelogram); length distal_length_m from the elbow to the tip S_i (spherical
  joint); its rear extension reaches crank_length_m behind the elbow, where the coupler is pinned.
* Each body's centre of mass `com_m` and inertia (about the centre of mass, axes of the body frame)
  `inertia_kgm2` = (ixx, iyy, izz, ixy, ixz, iyz) are given in that body's frame.
* Platform frame O'x'y'z': origin p, orientation Q = [q_x q_y q_z]; the three spherical joints and the
  redundant joints lie in the plane z' = 0, so q_z is the normal of the plane of the leg tips (eq. 1).
  Redundant joint i sits at b_i = joint_radius_m (cos alpha_i, sin alpha_i, 0), alpha_i = joint_azimuths_deg.
  PA1: revolute about z' at b_i; link of length l_i to S_i; beta_i is the angle about z' from b_i's
       direction to the link (b_i -> S_i); s_i = p + Q b_i - a_i with a_i = -l_i Q (cos(alpha_i + beta_i),
       sin(alpha_i + beta_i), 0), so q_z . a_i = 0 and |a_i| = l_i (Table 1).
  PA2, PA3: prismatic along t_i = (cos(alpha_i + gamma), sin(alpha_i + gamma), 0), gamma = axis_angle_deg
       (PA3: gamma = 0, radial; PA2: oblique); n_i = t_i x z' is the unit normal of the axis in the plane;
       s_i = p + Q (b_i + d_i t_i). For PA3 this is the paper's s_i = p + Q d_i with the vector
       d_i = b_i + d_i t_i (b_i = the neutral point on the radial axis).
  Body frames of the redundant parts: PA1 link i: origin b_i, x along the link, z = z'. Slider i: origin
  at S_i, x = t_i, z = z'.
* Motor order everywhere: n = 3 (leg - 1) + (joint - 1); names "motor {joint}-{leg}"; node id n + 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hilgate.configio import from_table, load_toml_extending, param
from hilgate.errors import ConfigError

PLATFORM_TYPES = ("pa1", "pa2", "pa3")


@dataclass(frozen=True)
class Body:
    """A rigid body's mass properties in its own frame (see the module docstring for each frame)."""

    mass_kg: float = param(doc="mass", unit="kg", range=(0.0, 50.0))
    com_m: tuple[float, ...] = param(doc="centre of mass in the body frame", unit="m", range=(-2.0, 2.0),
                                     length=3)
    inertia_kgm2: tuple[float, ...] = param(
        doc="inertia about the centre of mass, body axes: ixx, iyy, izz, ixy, ixz, iyz", unit="kg m^2",
        range=(-10.0, 10.0), length=6)

    def validate(self) -> None:
        ev = np.linalg.eigvalsh(self.inertia_matrix())
        if ev[0] < 0.0:
            raise ValueError(f"inertia_kgm2 (={self.inertia_kgm2}) is not positive semi-definite")
        tol = 1e-12 + 1e-9 * float(ev[2])
        if ev[0] + ev[1] < ev[2] - tol:
            raise ValueError(f"inertia_kgm2 (={self.inertia_kgm2}) violates the triangle inequality "
                             "of principal moments (not a physical body)")

    def inertia_matrix(self) -> np.ndarray:
        """The 3x3 inertia tensor about the centre of mass, in the body frame."""
        ixx, iyy, izz, ixy, ixz, iyz = self.inertia_kgm2
        return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])

    def com(self) -> np.ndarray:
        return np.array(self.com_m, dtype=float)


@dataclass(frozen=True)
class LegDescription:
    """Geometry, limits and bodies of one leg; the three legs are identical, placed at 120 degrees."""

    base_radius_m: float = param(doc="radius of the circle of the base points A_i", unit="m",
                                 range=(0.05, 2.0))
    base_azimuths_deg: tuple[float, ...] = param(
        doc="azimuth psi_i of each base point about z (counter-clockwise order)", unit="deg",
        range=(-360.0, 360.0), length=3)
    shoulder_height_m: float = param(doc="height of the shoulder axes above the base point", unit="m",
                                     range=(0.0, 1.0))
    shoulder_offset_m: float = param(doc="offset of the shoulder axes from the vertical axis, along the leg "
                                     "plane (towards the centre)", unit="m", range=(-0.5, 0.5))
    proximal_length_m: float = param(doc="shoulder to elbow (also the coupler's length)", unit="m",
                                     range=(0.01, 2.0))
    distal_length_m: float = param(doc="elbow to the tip S_i", unit="m", range=(0.01, 2.0))
    crank_length_m: float = param(doc="crank of the parallelogram (= distal rear extension)", unit="m",
                                  range=(0.005, 0.5))
    theta1_limits_deg: tuple[float, ...] = param(doc="motor 1 (base rotation) limits", unit="deg",
                                                 range=(-180.0, 180.0), length=2)
    theta2_limits_deg: tuple[float, ...] = param(doc="motor 2 (proximal link, from horizontal) limits",
                                                 unit="deg", range=(-180.0, 180.0), length=2)
    theta3_limits_deg: tuple[float, ...] = param(doc="motor 3 (distal link absolute angle) limits",
                                                 unit="deg", range=(-180.0, 180.0), length=2)
    parallelogram_limits_deg: tuple[float, ...] = param(
        doc="limits of theta2 - theta3 (the parallelogram must not flatten)", unit="deg",
        range=(-180.0, 180.0), length=2)
    base_link: Body = param(doc="link turned by motor 1; carries motors 2 and 3 (stators)")
    proximal: Body = param(doc="proximal link (driven by motor 2)")
    distal: Body = param(doc="distal link with its rear extension")
    crank: Body = param(doc="parallelogram crank (driven by motor 3)")
    coupler: Body = param(doc="parallelogram coupler, parallel to the proximal link")
    elbow: str = param("up", doc="inverse-kinematics branch: up = elbow above the shoulder-tip line "
                       "(theta3 < theta2)", choices=("up", "down"))

    def validate(self) -> None:
        names = ("theta1_limits_deg", "theta2_limits_deg", "theta3_limits_deg", "parallelogram_limits_deg")
        for name in names:
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name} (={[lo, hi]}) must be increasing")
        lo, hi = self.parallelogram_limits_deg
        if lo * hi <= 0.0 or abs(lo) >= 180.0 or abs(hi) >= 180.0:
            raise ValueError(f"parallelogram_limits_deg (={[lo, hi]}) must stay inside (0, 180) or (-180, 0)")
        if (self.elbow == "up") != (lo > 0.0):
            raise ValueError(f"parallelogram_limits_deg (={[lo, hi]}) has the wrong sign for elbow "
                             f"{self.elbow!r} (up: theta2 - theta3 > 0)")

    @property
    def mass_kg(self) -> float:
        """Total moving mass of a leg (seed 001: 3.61 kg)."""
        return sum(b.mass_kg for b in (self.base_link, self.proximal, self.distal, self.crank, self.coupler))

    def limits_rad(self) -> np.ndarray:
        """(3, 2) joint limits [theta1, theta2, theta3] in rad."""
        return np.radians(np.array([self.theta1_limits_deg, self.theta2_limits_deg, self.theta3_limits_deg]))

    def base_point(self, leg: int) -> np.ndarray:
        """A_i (leg = 0, 1, 2) in the base frame."""
        psi = math.radians(self.base_azimuths_deg[leg])
        return np.array([self.base_radius_m * math.cos(psi), self.base_radius_m * math.sin(psi), 0.0])


@dataclass(frozen=True)
class MotorDescription:
    """The nine direct-drive motors (seed 001: Maxon EC 90 flat, peak limited to 1.5 N m, 16384 counts).."""

    peak_torque_nm: float = param(1.5, doc="torque limit of the motors (seed 001)", unit="N m",
                                  range=(0.01, 100.0))
    rated_torque_mnm: int = param(500, doc="motor rated torque 0x6076; target torque is in per mille of it "
                                  "(a choice)", unit="mN m", range=(1, 100000))
    counts_per_turn: int = param(16384, doc="encoder resolution, quadrature (seed 001)", unit="counts",
                                 range=(4, 1 << 24))
    rotor_inertia_kgm2: float = param(5.06e-4, doc="rotor inertia about the motor axis (EC 90 flat class; a "
                                      "choice)", unit="kg m^2", range=(0.0, 1.0))

    def validate(self) -> None:
        if self.rated_torque_mnm * 32.767 < self.peak_torque_nm * 1000.0:
            raise ValueError(f"rated_torque_mnm (={self.rated_torque_mnm}) too small: the peak torque "
                             "does not fit an int16 per-mille target torque")

    @staticmethod
    def name(n: int) -> str:
        """'motor {joint}-{leg}' of motor index n = 3 (leg - 1) + (joint - 1)."""
        return f"motor {n % 3 + 1}-{n // 3 + 1}"


@dataclass(frozen=True)
class RevolutePlatform:
    """PA1: revolute redundant joints about z' at b_i, links of length l_i to the spherical joints."""

    joint_radius_m: float = param(doc="|b_i|: distance of the redundant joints from O'", unit="m",
                                  range=(0.005, 1.0))
    joint_azimuths_deg: tuple[float, ...] = param(doc="alpha_i: azimuth of b_i in the platform frame",
                                                  unit="deg", range=(-360.0, 360.0), length=3)
    link_lengths_m: tuple[float, ...] = param(doc="l_i = |a_i|, redundant joint to spherical joint", unit="m",
                                              range=(0.001, 1.0), length=3)
    body: Body = param(doc="platform body (without redundant links); frame O'x'y'z'")
    link: Body = param(doc="one redundant link (neglected by the controller's model); frame at b_i, "
                       "x along the link")
    beta_limits_deg: tuple[float, ...] = param((60.0, 120.0), doc="limits of beta_i (seed 001: 60-120 deg)",
                                               unit="deg", range=(-180.0, 180.0), length=2)
    beta_neutral_deg: float = param(90.0, doc="neutral beta_i (seed 001: 90 deg)", unit="deg",
                                    range=(-180.0, 180.0))

    def validate(self) -> None:
        lo, hi = self.beta_limits_deg
        if not lo <= self.beta_neutral_deg <= hi:
            raise ValueError(f"beta_neutral_deg (={self.beta_neutral_deg}) must be in [{lo}, {hi}]")

    @property
    def kind(self) -> str:
        return "revolute"

    @property
    def total_mass_kg(self) -> float:
        """Platform plus its three redundant links (seed 001: PA1 0.1833 kg)."""
        return self.body.mass_kg + 3.0 * self.link.mass_kg

    def redundancy_limits(self) -> tuple[float, float]:
        """Limits of the redundant parameters in SI (rad)."""
        return math.radians(self.beta_limits_deg[0]), math.radians(self.beta_limits_deg[1])

    def redundancy_neutral(self) -> float:
        return math.radians(self.beta_neutral_deg)

    def joint_points(self) -> np.ndarray:
        """(3, 3) rows b_i in the platform frame."""
        a = np.radians(self.joint_azimuths_deg)
        return self.joint_radius_m * np.stack([np.cos(a), np.sin(a), np.zeros(3)], axis=1)


@dataclass(frozen=True)
class PrismaticPlatform:
    """PA2/PA3: prismatic redundant joints in the platform plane, s_i = p + Q (b_i + d_i t_i)."""

    joint_radius_m: float = param(doc="|b_i|: distance of the neutral slider points from O'", unit="m",
                                  range=(0.005, 1.0))
    joint_azimuths_deg: tuple[float, ...] = param(doc="alpha_i: azimuth of b_i in the platform frame",
                                                  unit="deg", range=(-360.0, 360.0), length=3)
    axis_angle_deg: float = param(doc="gamma: slider axis t_i measured from b_i's direction about z' "
                                  "(0 = radial, PA3)", unit="deg", range=(-89.0, 89.0))
    d_limits_m: tuple[float, ...] = param(doc="limits of the slider displacements d_i", unit="m",
                                          range=(-0.5, 0.5), length=2)
    body: Body = param(doc="platform body (without sliders); frame O'x'y'z'")
    slider: Body = param(doc="one slider carrying a spherical joint (neglected by the controller's model); "
                         "frame at S_i, x = t_i")
    d_neutral_m: float = param(0.0, doc="neutral d_i", unit="m", range=(-0.5, 0.5))

    def validate(self) -> None:
        lo, hi = self.d_limits_m
        if not lo < hi:
            raise ValueError(f"d_limits_m (={[lo, hi]}) must be increasing")
        if not lo <= self.d_neutral_m <= hi:
            raise ValueError(f"d_neutral_m (={self.d_neutral_m}) must be in [{lo}, {hi}]")

    @property
    def kind(self) -> str:
        return "prismatic"

    @property
    def total_mass_kg(self) -> float:
        """Platform plus its three sliders (seed 001: PA3 0.187 kg)."""
        return self.body.mass_kg + 3.0 * self.slider.mass_kg

    def redundancy_limits(self) -> tuple[float, float]:
        return self.d_limits_m[0], self.d_limits_m[1]

    def redundancy_neutral(self) -> float:
        return self.d_neutral_m

    def joint_points(self) -> np.ndarray:
        """(3, 3) rows b_i in the platform frame."""
        a = np.radians(self.joint_azimuths_deg)
        return self.joint_radius_m * np.stack([np.cos(a), np.sin(a), np.zeros(3)], axis=1)

    def axes(self) -> np.ndarray:
        """(3, 3) rows t_i, unit slider axes in the platform frame."""
        a = np.radians(self.joint_azimuths_deg) + math.radians(self.axis_angle_deg)
        return np.stack([np.cos(a), np.sin(a), np.zeros(3)], axis=1)

    def normals(self) -> np.ndarray:
        """(3, 3) rows n_i = t_i x z', unit normals of the slider axes in the platform plane."""
        t = self.axes()
        return np.stack([t[:, 1], -t[:, 0], np.zeros(3)], axis=1)


@dataclass(frozen=True)
class Platforms:
    pa1: RevolutePlatform = param(doc="PA1: revolute redundant joints (built in seed 001)")
    pa2: PrismaticPlatform = param(doc="PA2: oblique prismatic redundant joints (not built in seed 001)")
    pa3: PrismaticPlatform = param(doc="PA3: radial prismatic redundant joints (built in seed 001)")

    def validate(self) -> None:
        if abs(self.pa3.axis_angle_deg) > 1e-9:
            raise ValueError(f"pa3.axis_angle_deg (={self.pa3.axis_angle_deg}) must be 0: PA3 slides "
                             "radially (s_i = p + Q d_i)")


@dataclass(frozen=True)
class HomeDescription:
    position_m: tuple[float, ...] = param(doc="platform origin p at the home pose (Q = identity, redundant "
                                          "parameters neutral)", unit="m", range=(-2.0, 2.0), length=3)


@dataclass(frozen=True)
class WorkspaceDescription:
    """The region random poses are drawn from (tests, benchmarks, trajectory checks); a choice."""

    center_m: tuple[float, ...] = param(doc="centre of the position region", unit="m", range=(-2.0, 2.0),
                                        length=3)
    horizontal_radius_m: float = param(doc="radius of the cylinder of positions", unit="m", range=(0.0, 1.0))
    vertical_half_range_m: float = param(doc="half height of the cylinder of positions", unit="m",
                                         range=(0.0, 1.0))
    tilt_max_deg: float = param(doc="largest angle between q_z and the vertical", unit="deg",
                                range=(0.0, 89.0))
    torsion_max_deg: float = param(doc="largest rotation about the platform normal", unit="deg",
                                   range=(0.0, 179.0))


@dataclass(frozen=True)
class ForwardKinematicsSettings:
    tolerance: float = param(1e-7, doc="stop when |f| <= tolerance (seed 001: 1e-7); f in m", unit="m",
                             range=(1e-15, 1e-3))
    max_iterations: int = param(20, doc="Newton iteration cap", range=(1, 200))
    condition_limit: float = param(100.0, doc="largest condition number of the planar Newton matrix "
                                   "(rotation scaled by the joint radius); 3 to 5.2 inside the limits of "
                                   "the design",
                                   range=(10.0, 1e15))
    redundancy_margin: float = param(0.25, doc="a solution whose redundant parameter is outside its limits "
                                     "by more than this fraction of the range is refused (another assembly "
                                     "mode)",
                                     range=(0.0, 10.0))


@dataclass(frozen=True)
class HybridDescription:
    """Everything the kinematics, the dynamics and the plant need to know about the hybrid robot."""

    legs: LegDescription = param(doc="the three identical legs")
    motors: MotorDescription = param(doc="the nine motors")
    platforms: Platforms = param(doc="the three articulated platform types")
    home: HomeDescription = param(doc="home pose")
    workspace: WorkspaceDescription = param(doc="sampling workspace")
    name: str = param("hybrid-6+3", doc="robot name")
    gravity_m_s2: float = param(9.81, doc="gravity acceleration, along -z", unit="m/s^2", range=(0.0, 30.0))
    mounting: str = param("standing", doc="standing: base on the floor, platform above (z up)",
                          choices=("standing",))
    fk: ForwardKinematicsSettings = param(ForwardKinematicsSettings(),
                                          doc="forward kinematics solver settings")
    source: str = param("", doc="file the description was loaded from (filled in by load_description)")

    def platform(self, kind: str) -> RevolutePlatform | PrismaticPlatform:
        """The platform named 'pa1', 'pa2' or 'pa3'; raises ConfigError otherwise."""
        if kind not in PLATFORM_TYPES:
            raise ConfigError(f"platform {kind!r} is not one of {', '.join(PLATFORM_TYPES)}")
        plat: RevolutePlatform | PrismaticPlatform = getattr(self.platforms, kind)
        return plat

    @property
    def gravity(self) -> np.ndarray:
        return np.array([0.0, 0.0, -self.gravity_m_s2])

    def home_pose(self, kind: str) -> Pose:
        plat = self.platform(kind)
        r = plat.redundancy_neutral()
        return Pose(np.array(self.home.position_m, dtype=float), np.eye(3), np.full(3, r))


@dataclass(slots=True)
class Pose:
    """Platform pose (p, Q) and redundant parameters r (beta_i in rad for PA1, d_i in m for PA2/PA3)."""

    p: np.ndarray
    Q: np.ndarray  # the paper's symbol: columns q_x, q_y, q_z
    r: np.ndarray

    def copy(self) -> Pose:
        return Pose(self.p.copy(), self.Q.copy(), self.r.copy())


def load_description(path: str | Path) -> HybridDescription:
    """Load a robot description (config/robots/hybrid.toml) strictly. A description may extend another
    (`extends = "hybrid.toml"`, relative to the file) and change some of its keys, e.g. a platform's mass.

    Raises ConfigError naming the file and the key (unknown key, missing key, wrong type, out of range).
    """
    p = Path(path)
    table = load_toml_extending(p)
    table = dict(table)
    if "source" in table:
        raise ConfigError(f"{p}: key 'source' is filled in by the loader, remove it")
    table["source"] = str(p)
    return from_table(HybridDescription, table, source=str(p))
