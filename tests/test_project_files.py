"""The files a user and a packager look for: LICENSE (the BSD-3-Clause text pyproject.toml
declares, copyright the eelume-tpic developers) and CITATION.cff (Citation File Format 1.2.0:
the toolkit, at the version pyproject.toml gives, and the paper it implements)."""

from __future__ import annotations

import sys
from pathlib import Path

import yaml

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
PAPER = "Robust Task-Priority Impedance Control for Vehicle-Manipulator Systems"


def test_license_is_the_declared_bsd_3_clause() -> None:
    assert PYPROJECT["project"]["license"] == "BSD-3-Clause"
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("BSD 3-Clause License")
    assert "the eelume-tpic developers" in text.splitlines()[2]
    for clause in (
        "1. Redistributions of source code must retain",
        "2. Redistributions in binary form must reproduce",
        "3. Neither the name of the copyright holder",
        'THIS SOFTWARE IS PROVIDED BY THE COPYRIGHT HOLDERS AND CONTRIBUTORS "AS IS"',
    ):
        assert clause in text


def _authors_ok(authors: object) -> bool:
    return (
        isinstance(authors, list)
        and len(authors) > 0
        and all(isinstance(a, dict) and (a.get("name") or a.get("family-names")) for a in authors)
    )


def test_citation_file_is_cff_1_2_0_for_the_toolkit_and_the_paper() -> None:
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    # the required keys of CFF 1.2.0 and the keys it allows at the top level
    assert cff["cff-version"] == "1.2.0"
    assert {"cff-version", "message", "title", "authors"} <= set(cff)
    allowed = {
        "abstract", "authors", "cff-version", "commit", "contact", "date-released", "doi",
        "identifiers", "keywords", "license", "license-url", "message", "preferred-citation",
        "references", "repository", "repository-artifact", "repository-code", "title", "type",
        "url", "version",
    }  # fmt: skip
    assert set(cff) <= allowed, set(cff) - allowed
    assert cff["type"] == "software" and _authors_ok(cff["authors"])
    assert cff["version"] == PYPROJECT["project"]["version"]
    assert cff["license"] == PYPROJECT["project"]["license"]
    assert "eelume-tpic" in cff["title"]
    cited = [cff.get("preferred-citation"), *cff.get("references", [])]
    papers = [r for r in cited if r and r.get("title") == PAPER]
    assert len(papers) == 1
    (paper,) = papers
    assert paper["type"] == "article" and _authors_ok(paper["authors"])


def test_changelog_follows_keep_a_changelog_with_the_version() -> None:
    """CHANGELOG.md: an Unreleased section first, then one section per released version, the
    newest being pyproject.toml's version (semantic: MAJOR.MINOR.PATCH)."""
    import re

    version = PYPROJECT["project"]["version"]
    assert re.fullmatch(r"\d+\.\d+\.\d+", version), version
    text = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    assert "keepachangelog.com" in text and "semver.org" in text
    sections = re.findall(r"^## \[([^\]]+)\]", text, re.M)
    assert sections[0] == "Unreleased", sections
    assert sections[1] == version, sections
    for heading in re.findall(r"^### (.+)$", text, re.M):
        assert heading in {"Added", "Changed", "Deprecated", "Removed", "Fixed", "Security"}
