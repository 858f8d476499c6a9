"""Simulation: the environment the policies act in."""

from pdp.sim.env import EnvConfig, FootContact, HumanoidEnv

__all__ = ["EnvConfig", "FootContact", "HumanoidEnv"]
