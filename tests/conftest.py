"""Shared fixtures: the Eelume model and a floating UVMS from example-robot-data."""

from __future__ import annotations

import pytest
from support import bluevolta_hydro

from eelume.model.vehicle import VehicleModel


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
