"""Eelume vehicle-manipulator toolkit: the model of eq. (1) (Pinocchio rigid body + hydrodynamics),
the closed-loop simulator, the paper's study, visualisation and the ``eelume`` command.

Layers and where each paper equation lives: docs/architecture.md.
"""

from importlib.metadata import PackageNotFoundError, version

__all__ = ["__version__"]

try:
    #: The installed distribution's version (``eelume-tpic`` in pyproject.toml).
    __version__: str = version("eelume-tpic")
except PackageNotFoundError:  # a source tree that was never installed: say so, guess nothing
    __version__ = "0+unknown"
