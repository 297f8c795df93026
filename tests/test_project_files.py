"""The project's documents: the license that pyproject.toml names, and a CITATION.cff that is
valid Citation File Format 1.2.0 (validated with cffconvert, the format's own validator) and
agrees with pyproject.toml on the version and the license."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def test_the_license_file_is_the_mit_license_that_pyproject_names():
    text = (ROOT / "LICENSE").read_text()
    assert PROJECT["license"] == "MIT"
    assert text.startswith("MIT License\n")
    assert "Copyright (c) 2026 the navctl developers" in text
    assert "THE SOFTWARE IS PROVIDED \"AS IS\", WITHOUT WARRANTY OF ANY KIND" in text


def test_the_citation_file_agrees_with_pyproject():
    text = (ROOT / "CITATION.cff").read_text()
    assert re.search(r"^cff-version: 1\.2\.0$", text, re.M)
    assert re.search(rf"^version: {re.escape(PROJECT['version'])}$", text, re.M)
    assert re.search(rf"^license: {re.escape(PROJECT['license'])}$", text, re.M)


def test_the_citation_file_is_valid_citation_file_format():
    cffconvert = pytest.importorskip("cffconvert", reason="cffconvert is in the dev extra")
    citation = cffconvert.Citation((ROOT / "CITATION.cff").read_text())
    citation.validate()  # raises on anything the CFF 1.2.0 schema does not allow
    assert citation.cffobj["authors"] == [{"name": "navctl developers"}]
    (paper,) = citation.cffobj["references"]
    assert paper["title"].startswith("External control strategies for self-propelled particles")
    assert [a["family-names"] for a in paper["authors"]][:2] == ["Haeufle", "Bäuerle"]
    assert "doi" not in paper  # the paper's text gives none


def test_the_validation_would_catch_a_bad_citation_file():
    cffconvert = pytest.importorskip("cffconvert", reason="cffconvert is in the dev extra")
    from jsonschema.exceptions import ValidationError

    text = (ROOT / "CITATION.cff").read_text().replace("license: MIT", "license: NOT-A-LICENSE")
    with pytest.raises(ValidationError):
        cffconvert.Citation(text).validate()
