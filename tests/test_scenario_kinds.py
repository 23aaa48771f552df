"""A study is data: every committed scenario and sweep file names its ``kind``; the registry
builds the study of that kind; a missing, unknown or misplaced kind is a StudyKindError naming
the file and the known kinds; the executors of run_study give the same metrics."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import pytest

from eelume.cli import main
from eelume.errors import StudyKindError
from eelume.study.kinds import KINDS, read_kind
from eelume.study.registry import load_study
from eelume.study.scenario import DEFAULT_SCENARIO, load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = DEFAULT_SCENARIO.parent
SWEEPS = ROOT / "eelume" / "sweeps"

#: the kind of every committed file, written out by hand (not read from the files)
EXPECTED = {
    "bluevolta_intervention.toml": "stack",
    "bluevolta_wall.toml": "interaction",
    "docking.toml": "docking",
    "wall_contact.toml": "interaction",
    "wall_contact_bias.toml": "interaction",
}


def _expected(path: Path) -> str:
    if path.parent == SWEEPS:
        return "sweep"
    return EXPECTED.get(path.name, "paper" if path.name.startswith("paper") else "?")


COMMITTED = sorted([*SCENARIOS.glob("*.toml"), *SWEEPS.glob("*.toml")])


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.name)
def test_every_committed_file_names_its_kind(path: Path) -> None:
    assert read_kind(path) == _expected(path)


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.name)
def test_the_registry_builds_the_study_of_the_kind(path: Path) -> None:
    study = load_study(path)
    assert study.kind == _expected(path)
    assert study.scenario.source == str(path)
    variants = study.variants()
    assert variants and len({v.file for v in variants}) == len(variants)
    clone = pickle.loads(pickle.dumps(study))  # to the worker processes, without a setup
    assert clone._setup is None and [v.file for v in clone.variants()] == [v.file for v in variants]


def _without_kind(tmp_path: Path, replacement: str = "") -> Path:
    text = DEFAULT_SCENARIO.read_text(encoding="utf-8")
    assert text.count('kind = "paper"\n') == 1
    path = tmp_path / "s.toml"
    path.write_text(text.replace('kind = "paper"\n', replacement), encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("replacement", "needle"), [("", "no key 'kind'"), ('kind = "papers"\n', "'papers'")]
)
def test_a_missing_or_unknown_kind_names_the_file_and_the_known_kinds(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], replacement: str, needle: str
) -> None:
    path = _without_kind(tmp_path, replacement)
    with pytest.raises(StudyKindError) as info:
        load_study(path)
    assert needle in str(info.value) and str(path) in str(info.value)
    assert all(repr(kind) in str(info.value) for kind in KINDS)
    for argv in (["run", str(path)], ["paper", "--scenario", str(path)], ["sweep", str(path)]):
        assert main([*argv, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and str(path) in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_the_format_readers_refuse_a_kind_they_do_not_read(tmp_path: Path) -> None:
    path = _without_kind(tmp_path, 'kind = "stack"\n')
    with pytest.raises(StudyKindError, match="'stack' is not read here") as info:
        load_scenario(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["paper", "--scenario", str(SCENARIOS / "docking.toml")], "kind is 'docking', not"),
        (["sweep", str(SCENARIOS / "wall_contact.toml")], "kind is 'interaction', not 'sweep'"),
        (["run", str(SWEEPS / "robustness.toml")], "eelume sweep"),
    ],
)
def test_a_command_given_another_kind_points_to_the_right_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_the_sweep_hash_leaves_the_kind_line_out(tmp_path: Path) -> None:
    """The hash names what decides the results: the base scenario's kind line is not one of
    them (the committed sweep results keep their hash)."""
    from eelume.study.sweep_spec import load_sweep_spec

    spec_text = (SWEEPS / "robustness.toml").read_text(encoding="utf-8")
    assert spec_text.count('scenario = "paper"') == 1
    hashes = []
    for name, scenario in (("with", DEFAULT_SCENARIO), ("without", _without_kind(tmp_path))):
        spec = tmp_path / f"{name}.toml"
        text = spec_text.replace('scenario = "paper"', f'scenario = "{scenario}"')
        spec.write_text(text, encoding="utf-8")
        hashes.append(load_sweep_spec(spec).hash)
    assert hashes[0] == hashes[1] == load_sweep_spec(SWEEPS / "robustness.toml").hash


def _metrics(path: Path) -> dict:
    def strip(value):
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items() if "wall_time" not in k}
        return value

    return strip(json.loads((path / "metrics.json").read_text()))


@pytest.mark.slow
def test_the_executors_give_the_same_metrics(tmp_path: Path) -> None:
    """The paper study (two laws, 0.05 s) on worker processes and on Dask: the metrics of
    the serial run, and the same files in the run directory."""
    from eelume.study.paper import PaperStudy
    from eelume.study.study import run_study

    pytest.importorskip("distributed")
    study = PaperStudy.load().with_overrides(duration=0.05, laws=("impedance", "sliding"))
    run_study(study, tmp_path / "serial", executor="serial", progress=False)
    names = sorted(p.name for p in (tmp_path / "serial").iterdir())
    for executor in ("processes", "dask"):
        run_study(study, tmp_path / executor, executor=executor, processes=2, progress=False)
        assert _metrics(tmp_path / executor) == _metrics(tmp_path / "serial"), executor
        assert names == sorted(p.name for p in (tmp_path / executor).iterdir()), executor
        manifest = json.loads((tmp_path / executor / "manifest.json").read_text())
        assert manifest["inputs"]["kind"] == "paper" and manifest["complete"] is True
