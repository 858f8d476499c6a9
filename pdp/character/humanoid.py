"""The project's humanoid: one MJCF character on the DeepMimic skeleton.

Everything else (motion clips, the environment, the viewer) reads names, sizes and ids from
here. Frames: MuJoCo world, z up; at rest the character faces +x and its left is +y. Every
body frame is aligned with the world at rest (no body quaternions), so a joint's local
rotation is expressed in the same axes as the world.

Skeleton offsets are DeepMimic's ``humanoid3d`` (the URDF in ``pybullet_data`` scaled by 0.25)
turned from y up to z up: (x, y, z) -> (x, -z, y). Geoms, masses, limits and gains are ours.
Each ball joint of the skeleton is three hinges whose order is chosen per joint (see
``HINGE_ORDER``) so that the middle angle, the one that can reach gimbal lock, stays small on
the default clips; knees and elbows are one hinge.
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np


@dataclasses.dataclass(frozen=True)
class Geom:
    """One collision/visual geom of a body, in the body frame (metres, kg)."""

    kind: str  # "capsule" | "sphere" | "box"
    mass: float
    size: tuple[float, ...]  # capsule/sphere: (radius,); box: half sizes (x, y, z)
    fromto: tuple[float, ...] | None = None  # capsule end points (x0 y0 z0 x1 y1 z1)
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class Gains:
    """PD gains of one joint's hinges: kp (N m / rad), kd (N m s / rad), torque limit (N m),
    and the armature (reflected rotor inertia, kg m^2) that keeps the PD spring stable."""

    kp: float
    kd: float
    torque: float
    armature: float = 0.01


@dataclasses.dataclass(frozen=True)
class Body:
    """One body of the kinematic tree and the joint that connects it to its parent."""

    name: str
    parent: str | None
    pos: tuple[float, float, float]  # joint position in the parent frame (metres)
    joint: str  # "free" | "ball" | "hinge" | "fixed"
    geoms: tuple[Geom, ...]
    # ball: {axis letter: (lo, hi) degrees} in hinge order; hinge: {"h": (lo, hi)}.
    ranges: dict[str, tuple[float, float]] = dataclasses.field(default_factory=dict)
    gains: Gains | None = None


AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
# DeepMimic knees and elbows turn about their local z in the y-up frame, i.e. -y here. We keep
# DeepMimic's signs: knee flexion is negative, elbow flexion positive.
KNEE_ELBOW_AXIS = (0.0, -1.0, 0.0)

# Each ball joint's hinges are listed in its ``ranges`` in intrinsic order (first hinge applied
# first, as MuJoCo composes the joints of one body). The orders were chosen on the default
# clips: the largest |middle angle| over all 15 clips is 25 deg (chest, yzx), 39 (neck, zxy),
# 56 (hips, yxz), 51 (ankles, yxz) and 80 (shoulders, xzy).

# DeepMimic's gains scaled by 1.3 for our heavier (60 kg vs 45 kg) character. implicitfast
# integrates the damping implicitly but the PD spring explicitly, which is unstable once
# sqrt(kp / inertia) * dt nears 2. The feet and the twists of the limbs about their own axis
# have tiny inertia (sqrt(kp/I) dt = 1.2-1.75 at 120 Hz, and spinkick blew up), so those
# joints get armature that brings every hinge to <= 0.7 in the rest pose (tests check it).
_GAINS = {
    "chest": Gains(1300, 130, 260),
    "neck": Gains(130, 13, 65, armature=0.02),
    "hip": Gains(650, 65, 260, armature=0.08),
    "knee": Gains(650, 65, 200),
    "ankle": Gains(520, 52, 120, armature=0.08),
    "shoulder": Gains(520, 52, 130, armature=0.08),
    "elbow": Gains(390, 39, 80, armature=0.02),
}


def _capsule(mass: float, radius: float, a: tuple, b: tuple) -> Geom:
    return Geom("capsule", mass, (radius,), fromto=(*a, *b))


def _leg(side: str) -> list[Body]:
    s = 1.0 if side == "left" else -1.0
    # Hip ranges for the right leg; the left mirrors x and z (rotations about the forward and
    # vertical axes change sign under a left/right mirror, the one about y does not).
    hip = {"y": (-165.0, 45.0), "x": (-75.0, 35.0), "z": (-90.0, 70.0)}
    ankle = {"y": (-75.0, 75.0), "x": (-60.0, 60.0), "z": (-60.0, 60.0)}
    return [
        Body(f"{side}_hip", "pelvis", (0.0, s * 0.084887, 0.0), "ball",
             (_capsule(6.0, 0.065, (0, 0, -0.04), (0, 0, -0.38)),),
             _mirror(hip, s), _GAINS["hip"]),
        Body(f"{side}_knee", f"{side}_hip", (0.0, 0.0, -0.421546), "hinge",
             (_capsule(2.8, 0.05, (0, 0, -0.03), (0, 0, -0.37)),),
             {"h": (-165.0, 15.0)}, _GAINS["knee"]),
        Body(f"{side}_ankle", f"{side}_knee", (0.0, 0.0, -0.40987), "ball",
             (Geom("box", 0.9, (0.09, 0.045, 0.027), pos=(0.045, 0.0, -0.033)),),
             _mirror(ankle, s), _GAINS["ankle"]),
    ]


def _arm(side: str) -> list[Body]:
    s = 1.0 if side == "left" else -1.0
    # Right arm; abduction is a negative x rotation and raising the arm forward a negative y
    # rotation, both reaching past 180 deg in the cartwheel and backflip clips.
    shoulder = {"x": (-200.0, 60.0), "z": (-100.0, 100.0), "y": (-200.0, 200.0)}
    return [
        Body(f"{side}_shoulder", "chest", (-0.02405, s * 0.18311, 0.2435), "ball",
             (_capsule(1.7, 0.045, (0, 0, -0.03), (0, 0, -0.24)),),
             _mirror(shoulder, s), _GAINS["shoulder"]),
        Body(f"{side}_elbow", f"{side}_shoulder", (0.0, 0.0, -0.274788), "hinge",
             (_capsule(1.0, 0.037, (0, 0, -0.02), (0, 0, -0.23)),),
             {"h": (-15.0, 165.0)}, _GAINS["elbow"]),
        Body(f"{side}_wrist", f"{side}_elbow", (0.0, 0.0, -0.258947), "fixed",
             (Geom("sphere", 0.4, (0.04,), pos=(0.0, 0.0, -0.03)),)),
    ]


def _mirror(ranges: dict[str, tuple[float, float]], s: float) -> dict[str, tuple[float, float]]:
    """Right-side ranges as given (s = -1); the left side negates and swaps x and z."""
    if s < 0:
        return dict(ranges)
    return {a: ((-hi, -lo) if a in "xz" else (lo, hi)) for a, (lo, hi) in ranges.items()}


def _bodies() -> tuple[Body, ...]:
    bodies = [
        Body("pelvis", None, (0.0, 0.0, 0.0), "free",
             (_capsule(8.5, 0.09, (0, -0.06, 0.01), (0, 0.06, 0.01)),)),
        Body("chest", "pelvis", (0.0, 0.0, 0.236151), "ball",
             (_capsule(10.0, 0.10, (0, 0, -0.09), (0, 0, 0.05)),
              _capsule(11.5, 0.08, (-0.01, -0.08, 0.19), (-0.01, 0.08, 0.19))),
             {"y": (-45.0, 90.0), "z": (-50.0, 50.0), "x": (-50.0, 50.0)}, _GAINS["chest"]),
        Body("neck", "chest", (0.0, 0.0, 0.223894), "ball",
             (_capsule(0.8, 0.04, (0, 0, 0.0), (0, 0, 0.07)),
              Geom("sphere", 4.0, (0.095,), pos=(0.01, 0.0, 0.165))),
             {"z": (-90.0, 90.0), "x": (-55.0, 55.0), "y": (-70.0, 80.0)}, _GAINS["neck"]),
    ]
    for side in ("right", "left"):
        bodies += _arm(side)
    for side in ("right", "left"):
        bodies += _leg(side)
    return tuple(bodies)


BODIES: tuple[Body, ...] = _bodies()
BODY_NAMES: tuple[str, ...] = tuple(b.name for b in BODIES)
ROOT_BODY = "pelvis"


def _hinge_names(body: Body) -> list[str]:
    if body.joint == "ball":
        return [f"{body.name}_{axis}" for axis in body.ranges]
    if body.joint == "hinge":
        return [body.name]
    return []


# Hinge names in MuJoCo's qpos order (after the 7 free-joint coordinates): the action order.
JOINT_NAMES: tuple[str, ...] = tuple(n for b in BODIES for n in _hinge_names(b))
NUM_JOINTS = len(JOINT_NAMES)  # 28
NQ = 7 + NUM_JOINTS  # qpos: free root (position, wxyz quaternion), then the hinges
NV = 6 + NUM_JOINTS  # qvel: root linear (world) and angular (body) velocity, then the hinges
# The ball joints of the skeleton, each with its hinges (names) in order.
BALL_JOINTS: dict[str, tuple[str, ...]] = {
    b.name: tuple(_hinge_names(b)) for b in BODIES if b.joint == "ball"
}
HINGE_JOINTS: tuple[str, ...] = tuple(b.name for b in BODIES if b.joint == "hinge")
FOOT_GEOMS = {"left": "left_ankle_geom0", "right": "right_ankle_geom0"}
END_EFFECTORS = ("left_wrist", "right_wrist", "left_ankle", "right_ankle", "neck")
TOTAL_MASS = sum(g.mass for b in BODIES for g in b.geoms)

# Physics and control rates (see README "Rates"): 120 Hz physics under a 30 Hz policy.
PHYSICS_DT = 1.0 / 120.0
CONTROL_HZ = 30  # control steps per second
CONTROL_DT = 1.0 / CONTROL_HZ


def ball_axis_order(body_name: str) -> str:
    """Hinge order (e.g. "yxz") of a ball joint, as MuJoCo composes it."""
    return "".join(n[-1] for n in BALL_JOINTS[body_name])


def _geom_xml(body: Body, i: int, g: Geom) -> str:
    attrs = f'name="{body.name}_geom{i}" type="{g.kind}" mass="{g.mass:g}" class="body"'
    size = " ".join(f"{v:g}" for v in g.size)
    if g.fromto is not None:
        attrs += f' fromto="{" ".join(f"{v:g}" for v in g.fromto)}"'
    else:
        attrs += f' pos="{" ".join(f"{v:g}" for v in g.pos)}"'
    return f'<geom {attrs} size="{size}"/>'


def _joint_xml(body: Body) -> list[str]:
    if body.joint == "free":
        return ['<freejoint name="root"/>']
    arm = f' armature="{body.gains.armature:g}"' if body.gains is not None else ""
    if body.joint == "ball":
        return [
            f'<joint name="{body.name}_{a}" axis="{" ".join(f"{v:g}" for v in AXES[a])}" '
            f'range="{lo:g} {hi:g}"{arm}/>'
            for a, (lo, hi) in body.ranges.items()
        ]
    if body.joint == "hinge":
        lo, hi = body.ranges["h"]
        axis = " ".join(f"{v:g}" for v in KNEE_ELBOW_AXIS)
        return [f'<joint name="{body.name}" axis="{axis}" range="{lo:g} {hi:g}"{arm}/>']
    return []


def _body_xml(body: Body, children: dict[str | None, list[Body]], depth: int) -> str:
    pad = "  " * depth
    pos = " ".join(f"{v:g}" for v in body.pos)
    lines = [f'{pad}<body name="{body.name}" pos="{pos}">']
    lines += [pad + "  " + s for s in _joint_xml(body)]
    lines += [pad + "  " + _geom_xml(body, i, g) for i, g in enumerate(body.geoms)]
    lines += [_body_xml(c, children, depth + 1) for c in children.get(body.name, [])]
    lines.append(f"{pad}</body>")
    return "\n".join(lines)


def _actuator_xml(body: Body) -> list[str]:
    if body.gains is None:
        return []
    g = body.gains
    out = []
    for name in _hinge_names(body):
        lo, hi = body.ranges[name[-1] if body.joint == "ball" else "h"]
        out.append(
            f'<position name="{name}" joint="{name}" kp="{g.kp:g}" kv="{g.kd:g}" '
            f'forcerange="{-g.torque:g} {g.torque:g}" ctrlrange="{np.radians(lo):.6f} '
            f'{np.radians(hi):.6f}"/>'
        )
    return out


def mjcf(*, timestep: float = PHYSICS_DT, floor: bool = True) -> str:
    """The character's MJCF document (a string)."""
    children: dict[str | None, list[Body]] = {}
    for b in BODIES:
        children.setdefault(b.parent, []).append(b)
    root = children[None][0]
    floor_xml = (
        '<geom name="floor" type="plane" size="0 0 0.05" contype="0" conaffinity="1" '
        'condim="3" friction="1 0.005 0.0001" rgba="0.8 0.8 0.8 1"/>'
        if floor else ""
    )
    acts = "\n    ".join(a for b in BODIES for a in _actuator_xml(b))
    # Body geoms collide with the floor only (contype 1 x floor conaffinity 1); two body
    # geoms never collide (conaffinity 0), which filters self-collisions and keeps mj_step fast.
    return f"""<mujoco model="pdp_humanoid">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option timestep="{timestep:g}" integrator="implicitfast"/>
  <default>
    <joint type="hinge" damping="1" armature="0.01" limited="true"/>
    <default class="body">
      <geom contype="1" conaffinity="0" condim="3" friction="1 0.005 0.0001"
            rgba="0.55 0.62 0.78 1"/>
    </default>
  </default>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1" directional="true"/>
    {floor_xml}
{_body_xml(root, children, 2)}
  </worldbody>
  <actuator>
    {acts}
  </actuator>
</mujoco>
"""


@functools.lru_cache(maxsize=4)
def _cached_model(timestep: float, floor: bool) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(mjcf(timestep=timestep, floor=floor))


def load_model(*, timestep: float = PHYSICS_DT, floor: bool = True) -> mujoco.MjModel:
    """A fresh compiled copy of the character (callers may change options on it)."""
    return _cached_model(timestep, floor).__copy__()


@dataclasses.dataclass(frozen=True)
class ModelIds:
    """Ids looked up once per model, not every step."""

    bodies: np.ndarray  # (15,) body ids in BODY_NAMES order
    root: int
    foot_geoms: dict[str, int]
    floor_geom: int

    @classmethod
    def of(cls, model: mujoco.MjModel) -> ModelIds:
        bid = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)  # noqa: E731
        gid = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
        return cls(
            bodies=np.array([bid(n) for n in BODY_NAMES]),
            root=bid(ROOT_BODY),
            foot_geoms={side: gid(g) for side, g in FOOT_GEOMS.items()},
            floor_geom=gid("floor"),
        )
