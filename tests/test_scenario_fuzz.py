"""Random mutations of the shipped scenario file never give a traceback: the scenario loads (and
the study's setup builds from it, or refuses with an EelumeError), or ScenarioError names the
key (hypothesis, a bounded number of examples)."""

from __future__ import annotations

import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from support import text_mutations

from eelume.errors import EelumeError
from eelume.study.scenario import DEFAULT_SCENARIO, load_scenario

SCENARIO = DEFAULT_SCENARIO.read_text()


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text_mutations(SCENARIO))
def test_fuzz_mutated_scenarios_load_or_raise_eelume_errors(text: str) -> None:
    from eelume.study.setup import build_setup

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scenario.toml"
        path.write_text(text, encoding="utf-8")
        try:
            sc = load_scenario(path)
            setup = build_setup(sc)
        except EelumeError:
            return
        assert setup.q0.shape == (setup.plant.nq,)
        assert sc.simulation.duration > 0 and sc.simulation.dt > 0
