"""The simulated character: MJCF, names, ids and physical constants."""

from pdp.character.humanoid import (
    BALL_JOINTS,
    BODIES,
    BODY_NAMES,
    CONTROL_DT,
    CONTROL_HZ,
    END_EFFECTORS,
    FOOT_GEOMS,
    HINGE_JOINTS,
    JOINT_NAMES,
    NQ,
    NUM_JOINTS,
    NV,
    PHYSICS_DT,
    ROOT_BODY,
    TOTAL_MASS,
    ModelIds,
    ball_axis_order,
    load_model,
    mjcf,
)

__all__ = [
    "BALL_JOINTS", "BODIES", "BODY_NAMES", "CONTROL_DT", "CONTROL_HZ", "END_EFFECTORS", "FOOT_GEOMS",
    "HINGE_JOINTS", "JOINT_NAMES", "NQ", "NUM_JOINTS", "NV", "PHYSICS_DT", "ROOT_BODY", "TOTAL_MASS",
    "ModelIds", "ball_axis_order", "load_model", "mjcf",
]
