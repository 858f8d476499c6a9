"""PDP Sandbox: physics-based character animation via diffusion policy."""

__version__ = "0.1.0"
