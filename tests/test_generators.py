"""Generators of committed files are reproducible to the byte: ``python -m eelume.model.snake``
and ``python -m eelume.model.bluevolta`` write, into a temporary directory, exactly the committed
files.

The BlueVolta sidecar is computed with NumPy and Pinocchio from example-robot-data's URDF, so its
last bits may differ with their versions: every number in it survives a last-bit change, because
:func:`eelume.model.sidecar_writer.number` rounds to 12 significant digits (and writes a
magnitude below 1e-12 as 0.0). The Eelume's files keep the exact shortest text (``repr``): they
are products of Python floats of the parameters of docs/model.md (IEEE 754 operations, the same
on every platform) and angles of axis-aligned directions (``atan2`` of exact 0 and 1), which
the regeneration test checks as bytes.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eelume.model.sidecar_writer import DIGITS, number

ROOT = Path(__file__).resolve().parent.parent
URDF = ROOT / "urdf"
ROUNDED = [URDF / "bluevolta_bravo7_gripper.hydro.toml"]
FLOAT = re.compile(r"(?<![\w.])-?\d+\.\d+(?:e[-+]?\d+)?(?![\w.])")


def _module(name: str, *args: str) -> None:
    subprocess.run(
        [sys.executable, "-m", name, *args], cwd=ROOT, check=True, capture_output=True, timeout=600
    )


def test_the_eelume_generator_writes_the_committed_files(tmp_path: Path) -> None:
    _module("eelume.model.snake", str(tmp_path))
    for name in ("eelume.urdf", "eelume.hydro.toml"):
        assert (tmp_path / name).read_bytes() == (URDF / name).read_bytes(), name


def test_the_bluevolta_generator_writes_the_committed_sidecar(tmp_path: Path) -> None:
    out = tmp_path / "bluevolta.hydro.toml"
    _module("eelume.model.bluevolta", str(out))
    assert out.read_bytes() == (URDF / "bluevolta_bravo7_gripper.hydro.toml").read_bytes()


@pytest.mark.parametrize("path", ROUNDED, ids=lambda p: p.name)
def test_committed_numbers_survive_a_last_bit_change(path: Path) -> None:
    """Each number written, recomputed one ulp up or down, is written the same."""
    lines = path.read_text(encoding="utf-8").splitlines()
    if path.suffix == ".toml":  # the numbers, not the notes of the comments
        lines = [line.split("#")[0] for line in lines]
    texts = FLOAT.findall("\n".join(lines))
    assert len(texts) > 20, path
    for text in texts:
        x = float(text)
        assert number(x) == text, (path.name, text)  # written by number()
        if x == 0.0:  # a zero computed by cancellation may be tiny elsewhere
            others = [1e-17, -1e-17, 5e-324]
        else:
            others = [np.nextafter(x, math.inf), np.nextafter(x, -math.inf)]
        for other in others:
            assert number(other) == text, (path.name, text, repr(other))


def test_number_is_a_float_literal_that_reads_back_to_its_digits() -> None:
    rng = np.random.default_rng(7)
    values = [0.0, -0.0, 2.0, -3.0, 1e-11, 1e20, math.pi, math.inf, -math.inf]
    values += list(rng.standard_normal(200) * 10.0 ** rng.integers(-8, 8, 200))
    assert number(1e-13) == number(-1e-13) == "0.0"
    for x in values:
        text = number(x)
        assert re.fullmatch(r"-?(\d+\.\d*(e[-+]\d+)?|\d+(\.\d*)?e[-+]\d+|inf)", text), text
        assert float(text) == pytest.approx(x, rel=10.0 ** (1 - DIGITS), abs=0.0)
    assert number(-0.0) == "0.0" and number(2) == "2.0" and number(math.nan) == "nan"
