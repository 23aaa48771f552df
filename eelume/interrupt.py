"""A termination request that stays: the ``eelume`` command's SIGTERM handler
(:func:`eelume.cli.main`) raises ``KeyboardInterrupt`` wherever the main thread is, and Python
drops an exception raised while a finalizer or a ``__del__`` method runs (it prints "Exception
ignored in ..." and goes on). The handler therefore also records the request here, and the long
loops -- the executors of :func:`eelume.study.study.execute` and the simulator's loops -- call
:func:`check`, which raises it again: the command ends there at the latest."""

from __future__ import annotations

__all__ = ["check", "clear", "request", "requested"]

_REQUESTS: list[str] = []


def request(reason: str) -> None:
    """Record a termination request (``reason``: e.g. ``"signal 15"``, the message of the
    ``KeyboardInterrupt`` that :func:`check` raises)."""
    _REQUESTS.append(reason)


def requested() -> bool:
    """Whether a termination was requested and not cleared."""
    return bool(_REQUESTS)


def check() -> None:
    """``KeyboardInterrupt`` if a termination was requested (:func:`request`)."""
    if _REQUESTS:
        raise KeyboardInterrupt(_REQUESTS[0])


def clear() -> None:
    """Forget the requests (the command that received them has ended)."""
    _REQUESTS.clear()
