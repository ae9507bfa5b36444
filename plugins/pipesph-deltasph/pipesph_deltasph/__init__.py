"""delta-SPH density diffusion for pipesph (an example plugin)."""
__version__ = "0.1.0"
