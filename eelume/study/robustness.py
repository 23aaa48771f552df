"""Robustness maps of a sweep (placeholder until the maps land)."""

from __future__ import annotations

from pathlib import Path

from eelume.study.sweep_spec import SweepSpec


def write_maps(spec: SweepSpec, out: Path) -> list[Path]:
    return []
