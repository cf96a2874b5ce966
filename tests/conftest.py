"""Shared fixtures: writing small case files."""

import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CASES = REPO / "cases"


@pytest.fixture
def write_case(tmp_path):
    """Write a TOML case from a (dedented) string; returns its path."""

    def _write(text: str, name: str = "case.toml") -> Path:
        path = tmp_path / name
        path.write_text(textwrap.dedent(text))
        return path

    return _write
