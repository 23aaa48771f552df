"""The continuous-time study's step per law (eelume.study.continuous): the rates it is chosen
from, computed independently here, and the scenarios it builds; bad tables are clear errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from eelume.errors import ScenarioError
from eelume.study.continuous import continuous_scenario, law_rates, start_inertias
from eelume.study.paper import study_jobs
from eelume.study.scenario import DEFAULT_SCENARIO, load_scenario
from eelume.study.setup import build_setup

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)


@pytest.fixture(scope="module")
def setup():
    return build_setup(load_scenario())


def test_rates_are_the_damping_eigenvalues_and_the_sign_slope(setup):
    """lambda_max(Mbar_i^-1 D_i) by a general eigen solver of Mbar^-1 D (not the symmetric
    Cholesky form of the module), plus K_S/(eps lambda_min(Mbar_i)) for the sliding mode."""
    sc = setup.scenario
    inertias = start_inertias(setup)
    for law in sc.controller.laws:
        got = law_rates(setup, law, inertias)
        for name, Mbar, rate in zip(sc.tasks.order, inertias, got, strict=True):
            g = sc.gains[name]
            damping = np.linalg.eigvals(np.linalg.solve(Mbar, np.diag(g.D))).real.max()
            want = damping + (
                g.K_S.max() / (sc.controller.sign_epsilon * np.linalg.eigvalsh(Mbar).min())
                if law == "sliding_mode"
                else 0.0
            )
            assert rate == pytest.approx(want, rel=1e-10), (law, name)
    # the paper's study: the orientation level's sign slope sets the sliding-mode step
    assert 1.0e4 < max(law_rates(setup, "sliding_mode", inertias)) < 1.2e4


def test_each_law_gets_the_largest_step_its_rate_allows(setup):
    sc = setup.scenario
    study = sc.continuous_study
    assert study is not None and (study.dt, study.max_rate_dt) == (1e-3, 2.5)
    jobs = {j.name: j for j in study_jobs(sc) if j.group == "continuous"}
    assert {law: j.sc.simulation.dt for law, j in jobs.items()} == {
        "impedance": 1e-3,
        "sliding": 1e-3,
        "sliding_mode": 2e-4,
    }
    for law, job in jobs.items():
        rate = max(law_rates(setup, law))
        n = round(study.dt / job.sc.simulation.dt)
        assert rate * job.sc.simulation.dt <= study.max_rate_dt < rate * study.dt / max(n - 1, 1e-9)
        assert job.sc.simulation.continuous and job.sc.simulation.log_period == 1e-3
    assert continuous_scenario(sc, 1.0).simulation.dt == 1e-3
    assert continuous_scenario(sc, 2.5 / 1e-4).simulation.dt == pytest.approx(1e-4)


def test_bad_continuous_tables_are_clear_errors(tmp_path):
    text = DEFAULT_SCENARIO.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("max_rate_dt = 2.5", "max_rate_dt = 3.0"))
    with pytest.raises(ScenarioError, match=r"continuous_study.max_rate_dt' = 3.0 is outside"):
        load_scenario(bad)
    bad.write_text(text.replace("log_period_s = 0.001 ", "log_period_s = 0.0015 "))
    with pytest.raises(ScenarioError, match="log_period_s' must be an integer multiple of dt_s"):
        load_scenario(bad)
    bad.write_text(text.replace("max_rate_dt = 2.5", "max_rate_dt = 2.5\nstep = 1"))
    with pytest.raises(ScenarioError, match="step"):
        load_scenario(bad)
    off = tmp_path / "off.toml"
    off.write_text(text.replace("enabled = true", "enabled = false"))
    assert load_scenario(off).continuous_study is None
    assert [j.group for j in study_jobs(load_scenario(off))] == ["sampled"] * 3
    sc = load_scenario()
    odd = dataclasses.replace(
        sc, continuous_study=dataclasses.replace(sc.continuous_study, log_period=1e-3, dt=3e-3)
    )
    assert continuous_scenario(odd, 2.5 / 1e-3).simulation.dt == pytest.approx(1e-3)  # 3 ms / 3
    with pytest.raises(ScenarioError, match="not a multiple of the step"):
        continuous_scenario(odd, 2.5 / 1.5e-3)  # 3 ms / 2 = 1.5 ms: 1 ms is no multiple
    with pytest.raises(ScenarioError, match="no \\[continuous_study\\]"):
        continuous_scenario(dataclasses.replace(sc, continuous_study=None), 1.0)
