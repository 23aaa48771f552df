"""Shared fixtures: the Eelume model and a floating UVMS from example-robot-data.

BLAS runs single-threaded in the test processes and their children (studies, sweeps'
workers, notebook kernels): the matrices are at most a few tens of rows, and the suite runs one
worker per core (pyproject.toml's addopts), so BLAS threads would only compete for the cores.
OpenBLAS reads the variable when NumPy is first imported: pyproject.toml's addopts leave out
zarr's pytest plugin, which would import NumPy before this file.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import pytest  # noqa: E402
from support import bluevolta_hydro  # noqa: E402

from eelume.model.vehicle import VehicleModel  # noqa: E402


@pytest.fixture(scope="session")
def eelume() -> VehicleModel:
    return VehicleModel.eelume()


@pytest.fixture(scope="session")
def bluevolta() -> VehicleModel:
    import example_robot_data as erd

    model = erd.load("bluevolta_bravo7_gripper").model
    return VehicleModel(model, bluevolta_hydro(model), name="bluevolta_bravo7_gripper")


@pytest.fixture(params=["eelume", "bluevolta"])
def vehicle(request) -> VehicleModel:
    return request.getfixturevalue(request.param)
