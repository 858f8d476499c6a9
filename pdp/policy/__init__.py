"""Behaviour-cloned policies: the diffusion transformer, baselines, normalizers, checkpoints."""
