"""The structure index (eelume.library_index): a second process loads the compiled functions of
a structure without tracing it, with the same numbers bit for bit; an entry that no longer
fits (library gone, unreadable, another code version) is logged and traced again; what cannot
be named by plain data (a key holding an object, a virtual-machine build) is never stored; a
user's class enters a structure key with its code, so an edited class is a new structure."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import textwrap

import casadi as ca
import numpy as np
import pytest

from eelume import codegen, library_index
from eelume.parameters import fingerprint, type_identity


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("EELUME_TPIC_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("EELUME_TPIC_STRUCTURE_INDEX", raising=False)
    codegen.clear_memo()
    yield tmp_path / "cache"
    codegen.clear_memo()  # nothing of the private cache stays for the next test


def _compiled(name: str = "index_probe") -> codegen.Compiled:
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 2)
    y = ca.sin(x) * p[0] + ca.exp(-x * x) * p[1]
    return codegen.compile_functions([ca.Function(name, [x, p], [y])], "codegen")


def _counting(make):
    calls = []

    def counted():
        calls.append(1)
        return make()

    return counted, calls


def test_an_entry_gives_the_library_without_calling_make(private_cache):
    key = ("index probe", "structure-a", 3)
    make, calls = _counting(_compiled)
    first = library_index.stored(key, make)
    assert len(calls) == 1 and codegen.COUNTERS["index_writes"] >= 1
    (entry,) = library_index.index_dir().glob("*.json")
    assert json.loads(entry.read_text())["format"] == "eelume-structure/1"
    codegen.clear_memo()  # as a new process
    hits = codegen.COUNTERS["index_hits"]
    again = library_index.stored(key, make)
    assert len(calls) == 1 and codegen.COUNTERS["index_hits"] == hits + 1
    x, p = np.array([0.1, -0.4, 2.0]), np.array([1.5, -0.25])
    assert again.build == "codegen" and again.function.name() == first.function.name()
    assert np.array_equal(np.asarray(again.function(x, p)), np.asarray(first.function(x, p)))


def test_a_missing_library_or_a_bad_entry_is_logged_and_traced_again(private_cache, caplog):
    key = ("index probe", "structure-b")
    make, calls = _counting(_compiled)
    library_index.stored(key, make)
    (entry,) = library_index.index_dir().glob("*.json")
    for lib in private_cache.glob("*.so"):
        lib.unlink()
    codegen.clear_memo()
    with caplog.at_level(logging.WARNING, logger="eelume.codegen"):
        library_index.stored(key, make)
    assert (
        len(calls) == 2 and "is not in the cache" in caplog.text and "traced again" in caplog.text
    )
    entry.write_text("{not json")
    codegen.clear_memo()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="eelume.codegen"):
        library_index.stored(key, make)
    assert len(calls) == 3 and "not usable" in caplog.text


def test_what_plain_data_cannot_name_is_never_stored(private_cache):
    vm_build = lambda: codegen.compile_functions(  # noqa: E731
        [ca.Function("vm_probe", [x := ca.SX.sym("x")], [2 * x])], "function"
    )
    library_index.stored(("index probe", "virtual machine"), vm_build)
    library_index.stored(("index probe", object()), _compiled)  # repr names no content
    assert not list(library_index.index_dir().glob("*.json"))


def test_the_index_is_off_when_asked(private_cache, monkeypatch):
    with library_index.bypassed():
        library_index.stored(("index probe", "bypassed"), _compiled)
    monkeypatch.setenv("EELUME_TPIC_STRUCTURE_INDEX", "off")
    library_index.stored(("index probe", "off"), lambda: _compiled("index_probe_off"))
    assert not library_index.index_dir().exists()


def test_another_code_version_never_meets_the_entry(private_cache, monkeypatch):
    key = ("index probe", "structure-c")
    library_index.stored(key, _compiled)
    codegen.clear_memo()
    monkeypatch.setattr(library_index, "source_digest", lambda: "edited toolkit")
    make, calls = _counting(_compiled)
    library_index.stored(key, make)
    assert len(calls) == 1 and len(list(library_index.index_dir().glob("*.json"))) == 2


def _user_law(body: str) -> type:
    namespace: dict = {"__name__": "__main__"}
    exec(textwrap.dedent(body), namespace)  # a class defined outside the toolkit (a notebook)
    return namespace["UserLaw"]


def test_a_user_class_is_keyed_by_its_code():
    one = _user_law("class UserLaw:\n    def force(self, k, t):\n        return -t.x\n")
    same = _user_law("class UserLaw:\n    def force(self, k, t):\n        return -t.x\n")
    edited = _user_law("class UserLaw:\n    def force(self, k, t):\n        return -2 * t.x\n")
    assert type_identity(one) == type_identity(same) != type_identity(edited)
    assert fingerprint(one()) == fingerprint(same()) != fingerprint(edited())
    # the values its code reads besides its arguments: a module global, a class attribute
    ns: dict = {"__name__": "__main__"}
    exec(
        "K = 2.0\nclass Gain:\n    G = 1.0\n"
        "    def force(self, x):\n        return K * self.G * x\n",
        ns,
    )
    before = type_identity(ns["Gain"])
    ns["K"] = 3.0
    other_global = type_identity(ns["Gain"])
    ns["Gain"].G = 5.0
    assert len({before, other_global, type_identity(ns["Gain"])}) == 3
    from controllers.laws import SlidingLaw

    assert type_identity(SlidingLaw) == ("controllers.laws", "SlidingLaw")  # the source digest's


SECOND_PROCESS = """
import json, sys
import numpy as np
from eelume import codegen
from eelume.study.scenario import load_scenario
from eelume.study.setup import build_setup

setup = build_setup(load_scenario())
ctl = setup.controller("sliding")
tau = ctl.command(0.0, setup.q0, setup.v0)
B = setup.plant.actuator_matrix(setup.q0)
traces = {"SymbolicDynamics", "TaskPriorityController", "RKMK4"}  # keys of traces, not libraries
traced = sorted({str(k[0]) for k in codegen._memo if "library" not in k} & traces)
json.dump({"tau": tau.tolist(), "B": B.tolist(), "traced": traced,
           "hits": codegen.COUNTERS["index_hits"], "runs": codegen.COUNTERS["compiler_runs"]},
          sys.stdout)
"""


@pytest.mark.slow
def test_a_second_process_traces_nothing_and_gets_the_same_numbers():
    """The paper's controller and plant, built in two processes: the second finds every
    library through the index (no symbolic dynamics, no controller trace, no compiler run)
    and computes the same tau and B(q) bit for bit."""

    def run() -> dict:
        out = subprocess.run(
            [sys.executable, "-c", SECOND_PROCESS], capture_output=True, text=True, timeout=600
        )
        assert out.returncode == 0, out.stderr[-3000:]
        return json.loads(out.stdout)

    first, second = run(), run()
    assert second["traced"] == [] and second["hits"] >= 2 and second["runs"] == 0
    assert second["tau"] == first["tau"] and second["B"] == first["B"]
