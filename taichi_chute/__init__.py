"""taichi-chute: DEM of dense granular density mixtures on a rough inclined plane.

Importing this package does not import Taichi; :class:`Simulation` does, on first use.
"""
__version__ = "0.1.0"

__all__ = ["Simulation", "__version__"]


def __getattr__(name):
    if name == "Simulation":
        from .simulation import Simulation
        return Simulation
    raise AttributeError(name)
