"""Every CLI error path prints one clear line and exits 2, before anything is simulated."""

from __future__ import annotations

import pytest

from eelume.cli import main

pytestmark = pytest.mark.slow  # the slow tier (pytest -m 'not slow' skips it)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["paper", "--laws", ""], "unknown law(s) ['']"),
        (["paper", "--laws", "sliding,sliding"], "given more than once"),
        (["paper", "--continuous", "--control-period", "0.002"], "takes no --control-period"),
        (["paper", "--duration", "1e9"], "above the limit of 1e+08"),
        (["paper", "--duration", "0.0015"], "the run would simulate 0.002 s"),
        (["paper", "--processes", "0"], "--processes must be a positive integer"),
        (["paper", "--processes", "-1"], "--processes must be a positive integer"),
        (["bench", "--compare", "/nonexistent/a.json", "/nonexistent/b.json"], "cannot read it"),
    ],
)
def test_bad_arguments_give_one_line_and_exit_2(argv, message, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path / "o")] if argv[0] == "paper" else argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err


def test_bench_checks_its_outputs_first(tmp_path, capsys):
    bad = tmp_path / "not-json.json"
    bad.write_bytes(b"\xff\xfe")
    assert main(["bench", "--compare", str(bad), str(bad)]) == 2
    assert "not a JSON file" in capsys.readouterr().err
    (tmp_path / "list.json").write_text("[1, 2]")
    assert main(["bench", "--compare", str(tmp_path / "list.json"), str(bad)]) == 2
    assert "not an object" in capsys.readouterr().err
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert main(["bench", "--json", str(a_file / "run.json")]) == 2
    assert "cannot be written" in capsys.readouterr().err


def test_an_unexpected_error_is_one_line_unless_debug(monkeypatch, capsys):
    import eelume.cli as cli

    def boom(args):
        raise ZeroDivisionError("boom")

    monkeypatch.setattr(cli, "_info", boom)  # the parser binds it when main() builds it
    assert main(["info"]) == 2
    err = capsys.readouterr().err
    assert "unexpected error: ZeroDivisionError: boom" in err and "Traceback" not in err
    with pytest.raises(ZeroDivisionError):
        main(["--debug", "info"])


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\x00\x01\x02\xff" * 50, "not UTF-8"),
        ("name = 'caf\xe9'\n".encode("latin-1"), "not UTF-8"),
    ],
)
def test_binary_and_latin1_scenarios_are_one_line(tmp_path, capsys, content, message):
    path = tmp_path / "scenario.toml"
    path.write_bytes(content)
    assert main(["paper", "--scenario", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and str(path) in err and len(err.splitlines()) == 1


def test_result_metadata_that_is_no_object_is_a_result_file_error(tmp_path, capsys):
    import numpy as np

    path = tmp_path / "r.npz"
    np.savez(path, metadata=np.array("[1, 2]"), t=np.zeros(3))
    assert main(["replay", str(path), "--html", str(tmp_path / "r.html")]) == 2
    err = capsys.readouterr().err
    assert "metadata" in err and str(path) in err and "Traceback" not in err


def test_a_short_run_prints_last_sample_values_as_such(tmp_path, capsys):
    """A run that ends before the transient is over does not call its numbers 'after the
    transient' on the command line either."""
    out = tmp_path / "paper"
    assert main(["paper", "--duration", "0.05", "--laws", "impedance", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "impedance: at the last sample max |x~1|" in printed
    assert "after the transient" not in printed
