"""User-visible text (docstrings and messages of gelkit, its built-in plugins and the bench
scripts, case files, the README) cites only what ships: no notes or issue numbers, no solver
options that do not exist, no case-file advice the validator refuses; every cited file and
README section is in the repository, and --help prints the case sections it names."""

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FORBIDDEN = {
    r"fe-notes|fe_notes": "notes that are not in the repository",
    r"\bissues? \d+|issue #\d+": "an issue number",
    r"\.\./shared|/work/shared": "a path outside the repository",
    r"\bMINRES\b": "a linear solver gelkit does not have",
    r"\[model\.params\]": "a section the validator refuses (parameters go directly in [model])",
}


def _python_strings(path: Path):
    """(line, text) of every string literal (docstrings, messages, help texts) of a module."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            yield node.lineno, node.value


def shipped_text():
    for path in (sorted((REPO / "gelkit").rglob("*.py")) + sorted((REPO / "plugins").rglob("*.py"))
                 + sorted((REPO / "bench").glob("*.py"))):  # bench: their docstrings are their --help
        for line, text in _python_strings(path):
            yield path, line, text
    for path in sorted((REPO / "cases").glob("*.toml")) + [REPO / "README.md"]:
        for line, text in enumerate(path.read_text().splitlines(), 1):
            yield path, line, text


def test_no_references_to_notes_issues_or_missing_options():
    bad = [f"{p.relative_to(REPO)}:{line}: {why}: {m.group(0)!r}"
           for p, line, text in shipped_text()
           for pattern, why in FORBIDDEN.items() for m in re.finditer(pattern, text)]
    assert not bad, "\n".join(bad)


CASE_NAME = re.compile(r"(?<![\w/])((?:fig|convergence|peo|chin)[\w.-]*\.toml)")
REPO_PATH = re.compile(r"(?<![\w/.])((?:bench|tests|cases|docs|gelkit|gelkit_builtins|plugins)/[\w./-]+"
                       r"\.(?:py|toml|md))")


def missing_files(text: str) -> list[str]:
    """Case names and repository paths cited in ``text`` that are not in the repository."""
    out = [c for c in CASE_NAME.findall(text) if not (REPO / "cases" / c).is_file()]
    return out + [p for p in REPO_PATH.findall(text)
                  if not (REPO / p).is_file() and not (REPO / "plugins" / p).is_file()]


def test_every_cited_case_and_doc_file_exists():
    missing = [f"{p.relative_to(REPO)}:{line}: {m}" for p, line, text in shipped_text()
               for m in missing_files(text)]
    assert not missing, "cited but not shipped:\n" + "\n".join(missing)


def test_the_checks_find_what_they_look_for(tmp_path):
    """The patterns match the kinds of text they must refuse (so the tests above can fail)."""
    samples = ["see fe-notes", "issue 5", "(AMG-CG, MINRES)", "[model.params]", "../shared/paper"]
    assert all(any(re.search(p, s) for p in FORBIDDEN) for s in samples)
    assert set(missing_files("see docs/peo-model.md, cases/fig9_nothing.toml and fig8.toml")) == {
        "docs/peo-model.md", "cases/fig9_nothing.toml", "fig8.toml"}
    assert missing_files("see gelkit_builtins/theory/flory_rehner.py, fig2_amax_map.toml") == []
    mod = tmp_path / "m.py"
    mod.write_text('"""Docstring citing fe-notes."""\nx = 1  # a comment is not shipped text\n')
    assert [t for _, t in _python_strings(mod)] == ["Docstring citing fe-notes."]


README_CITATION = re.compile(r"""README(?::\s*|,\s*")([^"()\n;]+?)["),.;]""")


def cited_readme_sections(text: str) -> list[str]:
    """The README sections ``text`` cites ("README: Case files", '(README, "Error estimate")')."""
    return [m.strip() for m in README_CITATION.findall(text)]


def test_every_cited_readme_section_exists():
    headings = [h.lstrip("#").strip().lower() for h in (REPO / "README.md").read_text().splitlines()
                if h.startswith("##")]
    bad = [f"{p.relative_to(REPO)}:{line}: README section {s!r}"
           for p, line, text in shipped_text() if p.name != "README.md"
           for s in cited_readme_sections(text) if not any(s.lower() in h for h in headings)]
    assert not bad, "cited README sections that do not exist:\n" + "\n".join(bad)
    assert cited_readme_sections('see README: case-file reference).') == ["case-file reference"]
    assert cited_readme_sections('(README, "Error estimate")') == ["Error estimate"]


def test_help_texts_print_every_bracketed_name():
    """Help texts name case sections as ``[geometry]``; the rendered --help of every command
    must print them (rich markup would eat a bare ``[word]``)."""
    import typer
    from typer.testing import CliRunner

    from gelkit.cli import app

    group = typer.main.get_command(app)
    runner = CliRunner()
    lost = []
    for name, cmd in [("", group), *group.commands.items()]:
        texts = [cmd.help or ""] + [getattr(p, "help", None) or "" for p in cmd.params]
        wanted = {b for t in texts for b in re.findall(r"\[[\w.]+\]", t)}
        res = runner.invoke(app, [name, "--help"] if name else ["--help"], env={"COLUMNS": "200"},
                            terminal_width=200)
        shown = " ".join(res.output.split())
        lost += [f"gelkit {name} --help: {b}" for b in sorted(wanted) if b not in shown]
    assert not lost, "\n".join(lost)
