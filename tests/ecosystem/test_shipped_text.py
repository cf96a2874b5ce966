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


CASE_NAME = re.compile(r"(?<![\w/])((?:fig|convergence|peo|chin|elastic|packing)[\w.-]*\.toml)")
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


#: a run time quoted as a measurement: "Run time: 48 s", "takes 5.2 min", "1.7 min with 1 worker"
RUN_TIME = re.compile(r"(?i)\brun ?times?\s*(?::|(?:of|was|is)\s+(?:about\s+|~)?\d)|\b(?:takes?|took)\s+(?:about\s+|~)?\d"
                      r"|(?<![\w.])~?\d+(?:\.\d+)?(?:\s(?:s|seconds)|\s?(?:min|minutes|ms|hours?))\b(?![-/\w])")


def _case_headers():
    for path in sorted((REPO / "cases").glob("*.toml")):
        for line, text in enumerate(path.read_text().splitlines(), 1):
            if text.lstrip().startswith("#"):
                yield path, line, text


def test_no_case_header_or_docstring_quotes_a_run_time():
    """Measured numbers live in the README's generated section (bench/measured.py), not in case
    headers and docstrings, where they go stale."""
    texts = [(p, line, t) for p, line, t in shipped_text() if p.suffix == ".py"]
    texts += [(p, line, t) for p, line, t in _case_headers()]
    bad = [f"{p.relative_to(REPO)}:{line}: {m.group(0)!r} in {t.strip()[:80]!r}"
           for p, line, t in texts for m in RUN_TIME.finditer(t)]
    assert not bad, "quoted run times (put them in bench/measured.py's README section):\n" + "\n".join(bad)


def test_the_run_time_pattern_finds_run_times():
    quoted = ["# Run time: 48 s with 2 workers", "run time of 5 min", "takes 5.2 min", "(L/l = 1.1 alone takes 8.5 min)",
              "1.7 min with 1 worker", "setup 0.28 s -> 0.05 s", "~20 min on the 2-core machine"]
    assert all(RUN_TIME.search(s) for s in quoted)
    fine = ["error against run time per run", "Error against run time of the Fig. 7 cell",
            "wall seconds of the companion solves",
            "Newton tol 1e-8", "D/d = 1.5 .. 10", "l/d = 5 .. 50", "(d = 10 nm, l = 200 nm)",
            "run_s (the run) beside estimate_s", "hex27 Q2/P1-disc mixed, level 0", "17s"]
    assert not [s for s in fine if RUN_TIME.search(s)]


def _measured():
    import importlib.util

    spec = importlib.util.spec_from_file_location("measured", REPO / "bench" / "measured.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_measured_section_is_the_generators_output():
    """The README's measured numbers are exactly what bench/measured.py renders from its records
    (bench/measured.json): nobody typed them, and regenerating changes nothing."""
    m = _measured()
    readme = (REPO / "README.md").read_text()
    records = m.load_records()
    assert records, "bench/measured.json has no records"
    assert m.section_of(readme) == m.render(records).strip()
    assert m.replace_section(readme, m.render(records)) == readme
    assert m.differences(readme, records) == [], "a generated block is not its render"
    assert m.rendered(readme, records) == readme


def test_every_generated_block_renders_and_rewrites_in_place():
    """Each study's block renders from a record (and says how to measure a missing one); replacing
    a block leaves the text around it and is idempotent."""
    m = _measured()
    for block, names in m.BLOCKS.items():
        empty = m.render_block(block, {})
        assert all(f"python bench/measured.py run {n}" in empty for n in names)
        b, e = m.markers(block)
        text = f"before\n{b}\nold\n{e}\nafter\n"
        once = m.replace_block(text, block, empty)
        assert once.startswith("before\n") and once.endswith("after\n") and m.block_of(once, block) == empty
        assert m.replace_block(once, block, empty) == once
    import pytest

    with pytest.raises(ValueError):
        m.replace_block("no markers", "packing", "x")


#: measured figures besides run times: CPU or wall seconds, speed ratios ("1.6× the CPU time",
#: "0.60x the previous version's", "2–4x it") and percentages of a cost ("overhead at 12–17 %")
MEASURED = [
    RUN_TIME,
    re.compile(r"(?i)\b(?:cpu|wall)(?:\s+times?)?\s*(?:of|at|was|is|:|=)?\s*~?\d+(?:\.\d+)?\s?(?:s|ms|min)\b"
               r"|\d+(?:\.\d+)?\s?(?:s|ms|min)\s+(?:of\s+)?(?:cpu|wall)\b"),
    re.compile(r"(?i)\d(?:\.\d+)?\s?[×x]\s*(?:the\s+|its\s+|as\s+)?(?:cpu|wall|time|faster|slower|speed|cost|less|"
               r"more|fewer|quicker|previous|baseline|it\b|that\b)"),
    re.compile(r"(?i)\b(?:overhead|cpu|wall|cost|costs|time|faster|slower|speed-?up)\b[^.%\n]{0,40}?\d+(?:\.\d+)?\s?%"
               r"|\d+(?:\.\d+)?\s?%[^.\n]{0,30}?\b(?:overhead|faster|slower|cpu|cost|time|of the run)\b"),
]
#: a setting's value, not a measurement: "`sweep.timeout` (10 s)", "= 30 s"
SETTING = re.compile(r"(?:`[\w.]+`\s*\(\s*|=\s*)$")


def measured_figures(text: str) -> list[str]:
    """The measured figures (run times, CPU/wall seconds, speed ratios, cost percentages) that
    ``text`` quotes, leaving out settings' values."""
    return [m.group(0) for pat in MEASURED for m in pat.finditer(text) if not SETTING.search(text[:m.start()])]


def test_the_measured_figure_patterns_find_measured_figures_only():
    quoted = ["at 1.6× the CPU time", "at 377 s CPU", "(141 s)", "1.55 s of CPU for the point", "0.60x the previous "
              "version's 2.58 s", "0.61x the CPU time for 11x less error", "wall time was 2–4x it",
              "puts the check's overhead at 12–17 %, against 20–35 %", "estimate cost 5 % of the runs", "CPU time 3 s",
              "3 × faster"]
    assert all(measured_figures(s) for s in quoted), [s for s in quoted if not measured_figures(s)]
    fine = ["scheduler that does not answer within `sweep.timeout` (10 s) is reported", "95 % / 99 % of it are in "
            "`thresholds.csv`", "a step uses at most 99 % of each point's distance", "max(10 × `solver.tol`, 1e-11)",
            "bulk-to-shear stiffness ratios of 10³–10⁴", "CPU times are the numbers to compare", "Python ≥ 3.10",
            "the largest relative error estimate (10 times it)", "2 cores", "α0 = 0.6", "a 2 × 2 array of cells"]
    assert not [s for s in fine if measured_figures(s)]


def _outside_generated(readme: str) -> str:
    """The README without the generated main section and blocks (their lines left empty, so line
    numbers stay)."""
    m = _measured()
    for b, e in [(m.BEGIN, m.END)] + [m.markers(block) for block in m.BLOCKS]:
        head, rest = readme.split(b)
        body, tail = rest.split(e)
        readme = head + "\n" * body.count("\n") + tail
    return readme


def test_the_readme_outside_its_generated_blocks_quotes_no_measured_figure():
    """Run times, CPU and wall seconds, speed ratios and cost percentages live in the generated
    section and blocks (bench/measured.py), where a rerun refreshes them; the README's prose states
    what they show and points at them."""
    text = _outside_generated((REPO / "README.md").read_text())
    bad = [f"README.md:{i}: {f!r} in {line.strip()[:90]!r}" for i, line in enumerate(text.splitlines(), 1)
           for f in measured_figures(line)]
    assert not bad, "hand-typed measurements outside the generated blocks:\n" + "\n".join(bad)


def test_no_case_header_quotes_a_measured_figure():
    bad = [f"{p.relative_to(REPO)}:{line}: {f!r}" for p, line, t in _case_headers() for f in measured_figures(t)]
    assert not bad, "measured figures in case headers (put them in bench/measured.py's README section):\n" + "\n".join(bad)


def test_the_measured_section_rewrites_in_place_idempotently():
    m = _measured()
    text = f"# title\n\nbefore\n\n{m.BEGIN}\nold numbers\n{m.END}\n\nafter\n"
    once = m.replace_section(text, "new numbers\n")
    assert once == f"# title\n\nbefore\n\n{m.BEGIN}\nnew numbers\n{m.END}\n\nafter\n"
    assert m.replace_section(once, "new numbers") == once and m.section_of(once) == "new numbers"
    import pytest

    for broken in ("no markers", f"{m.END} {m.BEGIN}", f"{m.BEGIN} {m.BEGIN} {m.END}"):
        with pytest.raises(ValueError):
            m.replace_section(broken, "x")


def test_a_restricted_study_changes_only_its_grid_and_searches():
    """bench/measured.py --grid/--only-refine: the case with another grid and fewer searches, and
    a note that the record (and so the README) carries."""
    import tomllib

    m = _measured()
    text = (REPO / "cases" / "fig6_capped_fibers.toml").read_text()
    new, note = m.restricted(text, ["geometry.D_over_d=3.0,3.5"], ["A"])
    old, case = tomllib.loads(text), tomllib.loads(new)
    assert case["sweep"]["parameters"]["geometry.D_over_d"] == [3.0, 3.5]
    assert case["sweep"]["parameters"]["geometry.L_over_l"] == old["sweep"]["parameters"]["geometry.L_over_l"]
    assert [r.get("maximize") for r in case["sweep"]["refine"]] == ["A"]
    assert {k: v for k, v in case.items() if k != "sweep"} == {k: v for k, v in old.items() if k != "sweep"}
    assert note == "D_over_d = 3.0, 3.5; refine searches of A only"
    assert m.restricted(text, [], []) == (text, "")


def test_packing_notes_resolve_a_difference_only_beyond_both_errors():
    """The packing block's sentences on arrangements: a change of a maximum (value or location)
    or a largest A counts as resolved only when it exceeds the sum of both ends' errors."""
    m = _measured()

    def ext(group, x, value, err=0.001, err_x=0.003):
        return {"extremum": "max A", "group": group, "over": "geometry.fiber_fraction", "x": x,
                "err_x": err_x, "value": value, "err_value": err, "on_boundary": False}

    text = m.arrangement_notes([ext("packing = square, stagger = 0", 0.04, 1.285),
                                ext("packing = square, stagger = 0.5", 0.09, 1.300),
                                ext("packing = hexagonal, stagger = 0", 0.041, 1.2855)])
    assert ("packing square, stagger 0 → 0.5: the maximum of A changes by +0.0150 ± 0.0020 (resolved) "
            "and moves by +0.0500 ± 0.0060 in fiber fraction (resolved)") in text
    assert ("stagger 0, packing square → hexagonal: the maximum of A changes by +0.0005 ± 0.0020 "
            "(not resolved) and moves by +0.0010 ± 0.0060 in fiber fraction (not resolved)") in text
    pts = [{"geometry.stagger": s, "geometry.L_over_l": 2.0, "geometry.packing": "square", "A": a,
            "err_A": 0.001} for s, a in ((0.0, 1.260), (0.25, 1.2705), (0.5, 1.272))]
    rec = {"case": "packing_stagger.toml", "title": "t", "measured": "2026-12-18", "commit": "x",
           "machine": {"cpu": "c", "cores": 2, "load": [0.0, 0.0]}, "wall_s": 1.0, "cpu_s": 1.0,
           "workers": 1, "status": "ok", "restricted": "", "reused_points": 0,
           "numbers": {"points_table": pts, "points_keys": ["geometry.stagger", "A", "err_A"]}}
    line = m.render_packing_capped(rec)[-1]
    assert "largest A 1.2720 at stagger 0.5, within the errors of stagger 0.25" in line
    assert "stagger 0 → 0.5 changes A by +0.0120 ± 0.0020 (resolved)" in line
