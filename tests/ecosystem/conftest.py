"""Shared: a small capped fiber cell (hex8, level 0) solved once per module."""

import textwrap

import pytest

CELL_CASE = """
[scene]
kind = "cell"
name = "c"
[model]
kind = "constant-chi"
[geometry]
kind = "fiber-cell"
d = 10.0
l_over_d = 2.0
L_over_l = 1.5
D_over_d = 2.0
element = "{element}"
part = "{part}"
[solver]
kind = "hex-fe"
linear = "direct"
tol = 1e-11
{solver}
"""


def cell_case(tmp_path, part="eighth", solver="", name="case.toml", geometry=None, element="hex8"):
    """Write the small cell case; ``geometry`` replaces the [geometry] section."""
    text = CELL_CASE.format(part=part, solver=textwrap.dedent(solver), element=element)
    if geometry is not None:
        head, rest = text.split("[geometry]")
        text = head + textwrap.dedent(geometry) + "[solver]" + rest.split("[solver]")[1]
    path = tmp_path / name
    path.write_text(text)
    return path


def run_cli(*args):
    from typer.testing import CliRunner

    from gelkit.cli import app

    return CliRunner().invoke(app, list(map(str, args)))


@pytest.fixture(scope="session")
def solved(tmp_path_factory):
    """{part: run folder} of the small cell solved as an eighth written whole (with XDMF and
    msh), as an eighth written as is, as the whole periodic cell, and that written as its eighth."""
    out = {}
    for key, part, solver in [("eighth_as_whole", "eighth", 'output_part = "whole"\nformats = ["xdmf", "msh"]'),
                              ("eighth", "eighth", ""), ("whole", "whole", ""),
                              ("whole_as_eighth", "whole", 'output_part = "eighth"')]:
        tmp = tmp_path_factory.mktemp(key)
        res = run_cli("run", cell_case(tmp, part, solver), "--out", tmp / "run", "--quiet")
        assert res.exit_code == 0, res.output
        out[key] = tmp / "run"
    return out
