"""The optional dependencies (pyproject.toml's extras) and the one check that names a missing one.

``pip install eelume-tpic`` installs what ``eelume paper`` needs. The rest is optional:

* ``sweep``: Monte-Carlo sweeps on ``dask.distributed`` (its dashboard needs ``bokeh``) with
  Parquet result files (``pyarrow``): ``eelume sweep``, :mod:`eelume.study.sweep`;
* ``viz``: the meshcat viewer, replays and offline HTML pages (``meshcat``, with ``pyzmq`` and
  ``u-msgpack-python``) and notebook display (``IPython``): ``eelume replay``,
  ``eelume paper --meshcat``, :mod:`eelume.viz.viewer`;
* ``zarr``: result files as Zarr (``.zarr.zip``: ``zarr`` with ``numcodecs``' ``pcodec``
  codec): ``eelume convert``'s default, ``SimulationResult.save("x.zarr.zip")`` and ``load``.

Every place that imports one of these modules calls :func:`require_extra` first, so a missing
module is reported as a :class:`~eelume.errors.MissingExtraError` that says which extra to
install instead of a bare ``ModuleNotFoundError``.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence

from eelume.errors import MissingExtraError

__all__ = ["EXTRAS", "require_extra"]

#: Extra name -> the top-level modules it provides (its distributions are in pyproject.toml).
EXTRAS: dict[str, tuple[str, ...]] = {
    "sweep": ("dask", "distributed", "pyarrow"),
    "viz": ("meshcat", "zmq", "umsgpack", "IPython"),
    "zarr": ("zarr", "numcodecs", "pcodec"),
}


def require_extra(extra: str, needed_for: str, modules: Sequence[str] | None = None) -> None:
    """Import the modules of an extra, or raise one error that names the extra to install.

    Args:
        extra: A key of :data:`EXTRAS` (``"sweep"``, ``"viz"``, ``"zarr"``).
        needed_for: What needs them, for the message (``"eelume sweep"``).
        modules: The modules to check (each one of the extra's); all of the extra's if None.

    Raises:
        MissingExtraError: A module does not import; the message names it, ``needed_for`` and
            ``pip install 'eelume-tpic[<extra>]'``.
        KeyError: ``extra`` is not an extra, or a module is not one of its modules (a
            programming error, not a user's).
    """
    provided = EXTRAS[extra]
    wanted = provided if modules is None else tuple(modules)
    for module in wanted:
        if module.split(".")[0] not in provided:
            raise KeyError(f"module {module!r} is not provided by the extra {extra!r}")
    for module in wanted:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise MissingExtraError(
                f"{needed_for} needs the optional module {module!r}, which is not installed "
                f"({type(exc).__name__}: {exc}); install the {extra!r} extra: "
                f"pip install 'eelume-tpic[{extra}]'"
            ) from exc
