"""The humanoid model: every figure of SkyAI's humanoid01 (docs/humanoid-model.md §1–5), once.

Everything that describes the robot lives here and only here: the simulator (robot/sim.py), the
tests and the pure-C benchmark driver (bench/sim_c.c, through :func:`export_text`) read it.
Units are SI and radians; quaternions are in ODE order (w, x, y, z). Frame: +x forward, +y left,
+z up. Link positions are the centres of mass relative to the base L0 in the zero (standing) pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

PI = math.pi

#: Each mass is the original gram figure times 1.2/0.7397, so the total is exactly 1.200 kg (§1.1).
MASS_SCALE = 1.2 / 0.7397


@dataclass(frozen=True)
class Link:
    """One rigid body with one geom; ``size`` is (lx, ly, lz) for a box, (r,) for a sphere and
    (r, cylinder length) for a capsule (caps excluded)."""

    name: str
    shape: str  # "box" | "sphere" | "capsule"
    size: tuple[float, ...]
    mass: float
    pos: tuple[float, float, float]
    #: Body orientation at the zero pose (w, x, y, z); L2/L5 are turned +90° about x.
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    #: ODE's direction (1 = x, 2 = y, 3 = z, in the body frame) of a capsule's mass distribution.
    #: SkyAI gives L2/L5 direction y while their geometry runs along body z (§1.1 quirk).
    mass_axis: int = 3


@dataclass(frozen=True)
class Joint:
    """A hinge from ``parent`` to ``child``; anchor relative to the base at the zero pose.
    ``lo``/``hi`` are None for the ankles, whose ODE stops at ±π would be ineffective."""

    name: str
    parent: int
    child: int
    axis: tuple[float, float, float]
    anchor: tuple[float, float, float]
    lo: float | None
    hi: float | None


@dataclass(frozen=True)
class Surface:
    """Contact surface between any two geoms (§2): infinite friction, bounce, soft CFM."""

    mu: float = math.inf
    bounce: float = 1e-5
    bounce_vel: float = 0.1
    soft_cfm: float = 0.001
    max_contacts: int = 10  # per geom pair


@dataclass(frozen=True)
class PD:
    """Embedded joint controller: tau = kp (q* - q) - kd dq, clipped to ±tau_max (§3)."""

    kp: float = 2.5
    kd: float = 0.08
    tau_max: float = 10.5 * 9.8 / 100.0  # 10.5 kgf·cm = 1.029 Nm


@dataclass(frozen=True)
class Pose:
    """Whole-body pose imposed kinematically at reset (§5.4)."""

    name: str
    base_pos: tuple[float, float, float]
    base_quat: tuple[float, float, float, float]
    q: tuple[float, ...]


@dataclass(frozen=True)
class Model:
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]
    base_height: float  # world z of the base COM in the zero pose
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.8)
    erp: float = 0.2  # ODE's default; SkyAI does not set it
    cfm: float = 1e-5
    fudge_factor: float = 0.8  # every hinge
    time_step: float = 0.0002  # physics step [s]
    control_step: float = 0.005  # trajectory generator / command period [s]
    surface: Surface = field(default_factory=Surface)
    pd: PD = field(default_factory=PD)
    poses: tuple[Pose, ...] = ()

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def total_mass(self) -> float:
        return sum(link.mass for link in self.links)

    @property
    def steps_per_control(self) -> int:
        return round(self.control_step / self.time_step)

    def pose(self, name: str) -> Pose:
        for p in self.poses:
            if p.name == name:
                return p
        known = ", ".join(p.name for p in self.poses)
        raise ValueError(f"unknown pose {name!r}; use one of: {known}")

    def joined_pairs(self) -> set[frozenset[int]]:
        """Link pairs joined by a hinge: they never collide (§2)."""
        return {frozenset((j.parent, j.child)) for j in self.joints}


def _g(grams: float) -> float:
    return grams / 1000.0 * MASS_SCALE


def _mirror(link: Link, name: str) -> Link:
    x, y, z = link.pos
    return Link(name, link.shape, link.size, link.mass, (x, -y, z), link.quat, link.mass_axis)


_Q90X = (math.cos(PI / 4), math.sin(PI / 4), 0.0, 0.0)

_LEFT_ARM = (
    Link("L_shoulder", "capsule", (0.012, 0.00561), _g(5.44), (0.0, 0.067490, 0.031075), _Q90X, 2),
    Link("L_upper_arm", "capsule", (0.012, 0.03550), _g(40.16), (0.0, 0.082295, 0.001325)),
    Link("L_forearm", "capsule", (0.012, 0.04827), _g(37.40), (0.0, 0.082295, -0.064560)),
)
_LEFT_LEG = (
    Link("L_hip", "sphere", (0.027,), _g(8.95), (0.0, 0.0282, -0.056190)),
    Link("L_thigh", "capsule", (0.018575, 0.02084), _g(67.84), (0.0, 0.0282, -0.106570)),
    Link("L_shank", "capsule", (0.018575, 0.02033), _g(40.16), (0.0, 0.0282, -0.164305)),
    Link("L_ankle", "sphere", (0.027,), _g(8.95), (0.0, 0.0282, -0.208765)),
    Link("L_foot", "box", (0.100, 0.061, 0.02852), _g(35.00), (0.0, 0.0330, -0.227835)),
)

LINKS: tuple[Link, ...] = (
    Link("torso", "box", (0.037, 0.10537, 0.09315), _g(219.60), (0.0, 0.0, 0.0)),
    Link("head", "box", (0.041, 0.021, 0.0394), _g(32.30), (0.0184, 0.0, 0.066275)),
    *_LEFT_ARM,
    *(_mirror(k, "R" + k.name[1:]) for k in _LEFT_ARM),
    *_LEFT_LEG,
    *(_mirror(k, "R" + k.name[1:]) for k in _LEFT_LEG),
)

_X, _Y, _Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)

JOINTS: tuple[Joint, ...] = (
    Joint("neck_yaw", 0, 1, _Z, (0.0084, 0.0, 0.046575), -0.5 * PI, 0.5 * PI),
    Joint("L_shoulder_pitch", 0, 2, _Y, (0.0, 0.052685, 0.031075), -0.5 * PI, 0.99 * PI),
    Joint("L_shoulder_roll", 2, 3, _X, (0.0, 0.082295, 0.031075), -0.99 * PI, PI / 12),
    Joint("L_elbow", 3, 4, _Y, (0.0, 0.082295, -0.028425), -0.5 * PI, 0.5 * PI),
    Joint("R_shoulder_pitch", 0, 5, _Y, (0.0, -0.052685, 0.031075), -0.5 * PI, 0.99 * PI),
    Joint("R_shoulder_roll", 5, 6, _X, (0.0, -0.082295, 0.031075), -PI / 12, 0.99 * PI),
    Joint("R_elbow", 6, 7, _Y, (0.0, -0.082295, -0.028425), -0.5 * PI, 0.5 * PI),
    Joint("L_hip_roll", 0, 8, _X, (0.0, 0.023, -0.034805), -0.5 * PI, PI / 9),
    Joint("L_hip_pitch", 8, 9, _Y, (0.0, 0.0282, -0.077575), -0.5 * PI, 0.5 * PI),
    Joint("L_knee", 9, 10, _Y, (0.0, 0.0282, -0.135565), -0.78 * PI, PI / 18),
    Joint("L_ankle_pitch", 10, 11, _Y, (0.0, 0.0282, -0.193045), None, None),
    Joint("L_ankle_roll", 11, 12, _X, (0.0, 0.023, -0.224485), None, None),
    Joint("R_hip_roll", 0, 13, _X, (0.0, -0.023, -0.034805), -PI / 9, 0.5 * PI),
    Joint("R_hip_pitch", 13, 14, _Y, (0.0, -0.0282, -0.077575), -0.5 * PI, 0.5 * PI),
    Joint("R_knee", 14, 15, _Y, (0.0, -0.0282, -0.135565), -0.78 * PI, PI / 18),
    Joint("R_ankle_pitch", 15, 16, _Y, (0.0, -0.0282, -0.193045), None, None),
    Joint("R_ankle_roll", 16, 17, _X, (0.0, -0.023, -0.224485), None, None),
)

#: Base COM height standing: half torso + thigh + shank + dhc + dhd + dhe (§1.3); feet at z = 0.
BASE_HEIGHT = 0.5 * 0.09315 + 0.05799 + 0.05748 + 0.03100 + 0.03144 + 0.01761

POSES: tuple[Pose, ...] = (
    Pose("standing", (0.0, 0.0, BASE_HEIGHT), (1.0, 0.0, 0.0, 0.0), (0.0,) * 17),
    # SkyAI lying.agent: torso pitched +83.5° about y, face down, head toward +x, arms forward.
    Pose(
        "lying",
        (0.0, 0.0, 0.0333726),
        (0.746079, 0.0, 0.665857, 0.000213249),
        (0.0, 2.59599, 0.0, 0.432102, 2.59599, 0.0, 0.432102, 0.0, 0.0398151, -0.646982,
         0.199234, 0.0, 0.0, 0.0398151, -0.646982, 0.199234, 0.0),
    ),
)

HUMANOID = Model(links=LINKS, joints=JOINTS, base_height=BASE_HEIGHT, poses=POSES)

#: Index constants (§1.1).
BASE, HEAD = 0, 1


def export_text(model: Model = HUMANOID) -> str:
    """The model as whitespace-separated text for the pure-C driver (bench/sim_c.c).

    Lines: ``world gx gy gz erp cfm fudge dt``; ``surface mu bounce bounce_vel soft_cfm maxc``
    (mu < 0 means infinity); ``pd kp kd tau_max``; ``base_height h``; ``links N`` then per link
    ``shape(0 box,1 sphere,2 capsule) s0 s1 s2 mass px py pz qw qx qy qz mass_axis``; ``joints N``
    then per joint ``parent child ax ay az x y z has_limits lo hi``; ``pose NAME px py pz qw qx qy
    qz q0 .. q16`` per pose.
    """
    r = repr
    out = [
        f"world {' '.join(map(r, model.gravity))} {r(model.erp)} {r(model.cfm)} "
        f"{r(model.fudge_factor)} {r(model.time_step)}",
        f"surface {r(-1.0 if math.isinf(model.surface.mu) else model.surface.mu)} "
        f"{r(model.surface.bounce)} {r(model.surface.bounce_vel)} {r(model.surface.soft_cfm)} "
        f"{model.surface.max_contacts}",
        f"pd {r(model.pd.kp)} {r(model.pd.kd)} {r(model.pd.tau_max)}",
        f"base_height {r(model.base_height)}",
        f"links {len(model.links)}",
    ]
    shape_id = {"box": 0, "sphere": 1, "capsule": 2}
    for k in model.links:
        size = (tuple(k.size) + (0.0, 0.0, 0.0))[:3]
        out.append(
            f"{shape_id[k.shape]} {' '.join(map(r, size))} {r(k.mass)} {' '.join(map(r, k.pos))} "
            f"{' '.join(map(r, k.quat))} {k.mass_axis}"
        )
    out.append(f"joints {len(model.joints)}")
    for j in model.joints:
        lim = "0 0.0 0.0" if j.lo is None else f"1 {r(j.lo)} {r(j.hi)}"
        out.append(
            f"{j.parent} {j.child} {' '.join(map(r, j.axis))} {' '.join(map(r, j.anchor))} {lim}"
        )
    for p in model.poses:
        out.append(
            f"pose {p.name} {' '.join(map(r, p.base_pos))} {' '.join(map(r, p.base_quat))} "
            f"{' '.join(map(r, p.q))}"
        )
    return "\n".join(out) + "\n"
