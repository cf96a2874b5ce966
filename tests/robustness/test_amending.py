"""A finished run folder edited through gelkit (``gelkit.output.amending``) stays gelkit's: a
rerun replaces what was rewritten; the same edit made behind gelkit's back makes the rerun
refuse the folder. Redrawing a sweep figure (``cell_plots.replot``) goes through it."""

import pytest
from typer.testing import CliRunner

from gelkit.cli import app
from gelkit.errors import CaseError
from gelkit.output import MANIFEST, amending, atomic_write

CASE = """\
[scene]
kind = "chi-phi"
plot = false
phi = {start = 0.05, stop = 0.5, num = 5}
[model]
kind = "constant-chi"
"""


def _run(case, out):
    return CliRunner().invoke(app, ["run", str(case), "--out", str(out), "--quiet"])


def _first_run(tmp_path):
    case, out = tmp_path / "c.toml", tmp_path / "out"
    case.write_text(CASE)
    res = _run(case, out)
    assert res.exit_code == 0, res.output
    csvs = sorted(p for p in out.iterdir() if p.suffix == ".csv")
    assert csvs
    return case, out, csvs[0]


def test_a_file_rewritten_through_amending_is_still_cleared_by_a_rerun(tmp_path):
    case, out, csv = _first_run(tmp_path)
    with amending(out) as root:
        atomic_write(root / csv.name, "edited\n")
        atomic_write(root / "extra.txt", "a figure redrawn, say\n")
    res = _run(case, out)
    assert res.exit_code == 0, res.output
    assert csv.read_text() != "edited\n" and not (out / "extra.txt").exists()


def test_the_same_edit_behind_gelkits_back_makes_the_rerun_refuse(tmp_path):
    case, out, csv = _first_run(tmp_path)
    csv.write_text("edited\n")
    res = _run(case, out)
    assert res.exit_code == 2, res.output
    assert csv.read_text() == "edited\n"  # the user's edit is kept


def test_amending_refuses_a_folder_gelkit_did_not_write(tmp_path):
    (tmp_path / "mine").mkdir()
    with pytest.raises(CaseError, match=f"not a gelkit run folder .no {MANIFEST}"):
        with amending(tmp_path / "mine"):
            pass
