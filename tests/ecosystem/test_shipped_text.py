"""User-visible text (docstrings and messages of gelkit and its built-in plugins, case files,
the README) cites only what ships: no notes or issue numbers, no solver options that do not
exist, no case-file advice the validator refuses, and every cited file is in the repository."""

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
    for path in sorted((REPO / "gelkit").rglob("*.py")) + sorted((REPO / "plugins").rglob("*.py")):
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
