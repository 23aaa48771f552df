"""Exception hierarchy of the toolkit.

Every error names the quantity, what was expected, and where it came from (file, element,
task or level name). All derive from :class:`EelumeError`, so ``except EelumeError`` catches
anything the toolkit raises on purpose.
"""

from __future__ import annotations

__all__ = [
    "BackendError",
    "CodegenError",
    "ControllerError",
    "DivergenceError",
    "EelumeError",
    "MissingExtraError",
    "ModelFileError",
    "OutputError",
    "ParameterError",
    "ResultFileError",
    "ScenarioError",
    "ServerError",
    "ShapeError",
    "SingularityError",
    "StateError",
    "StructureError",
    "StudyKindError",
    "TaskError",
    "VisualizationError",
]


class EelumeError(Exception):
    """Base class of every error raised on purpose by the toolkit."""


class ModelFileError(EelumeError):
    """A robot description or parameter file is missing or malformed.

    The message names the file and, where it applies, the element or key.
    """


class ParameterError(EelumeError, ValueError):
    """A physical parameter is out of range (non-positive density, volume, limit, ...)."""


class StructureError(ParameterError):
    """New numbers do not fit a compiled function's structure (a nonzero where its code has a
    structural zero, :mod:`eelume.parameters`): they need other generated code."""


class ShapeError(EelumeError, ValueError):
    """An array has the wrong shape; the message states the expected shape."""


class StateError(EelumeError, ValueError):
    """A state (q, v, tau) is not admissible: non-finite entries, non-unit quaternion, ..."""


class TaskError(EelumeError, ValueError):
    """A task or task stack is ill-defined (unknown frame, wrong size, constant expression)."""


class ControllerError(EelumeError, ValueError):
    """Invalid controller gains, references or configuration."""


class SingularityError(EelumeError, ArithmeticError):
    """The extended Jacobian lost rank (paper Assumption 4); the message names the level."""


class DivergenceError(StateError):
    """A simulation left the admissible states (non-finite, singular, ...). ``result`` holds the
    :class:`~eelume.sim.result.SimulationResult` up to the last finite step (or None)."""

    def __init__(self, message: str, result: object = None) -> None:
        super().__init__(message)
        self.result = result

    def __reduce__(self) -> tuple:  # picklable with its result (multiprocessing workers)
        return (type(self), (str(self), self.result))


class CodegenError(EelumeError, RuntimeError):
    """A CasADi function cannot be generated, compiled or loaded as asked (names the build)."""


class BackendError(EelumeError, ValueError):
    """The compiled backend cannot take an extension (a law, task error or reference that
    cannot be traced symbolically); the message names it and says what to do."""


class OutputError(EelumeError, OSError):
    """An output directory or file cannot be written as asked (not a directory, not writable,
    locked by another run, equal to an input); the message names the path."""


class ServerError(EelumeError, OSError):
    """A server or cluster named by the user (a Dask scheduler, a meshcat server) is not a
    valid address or does not answer; the message names the option and the address."""


class ResultFileError(EelumeError):
    """A saved simulation result is missing or corrupt."""


class ScenarioError(EelumeError, ValueError):
    """A scenario file is malformed; the message names the key."""


class MissingExtraError(EelumeError, ImportError):
    """A command or module needs an optional dependency that is not installed; the message names
    the missing module, what needs it and the extra that installs it
    (``pip install 'eelume-tpic[EXTRA]'``); raised by :func:`eelume.extras.require_extra`."""


class VisualizationError(EelumeError, ValueError):
    """The visualisation cannot show what it was given (a model without geometry, a frame it
    does not have, wrong sizes); raised by :mod:`eelume.viz.viewer`."""


class StudyKindError(ScenarioError):
    """A study file (scenario or sweep spec) has no ``kind`` key or one that no study is
    registered for; the message names the file and the known kinds."""
