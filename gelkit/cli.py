"""The ``gelkit`` command line: run, validate, plugins, mesh.

Exit codes: 0 success, 2 bad input (case file, options, missing plugin, an output folder that
holds files gelkit did not write or that another run is using), 1 failure (including a sweep
with failed points), 128 + signal number for a run stopped by a signal (130 Ctrl-C, 143 SIGTERM).
Only this module maps errors to exit codes; the library raises.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from gelkit import __version__
from gelkit.errors import CaseError, GelkitError, Interrupted
from gelkit.startup import defer_unused_numpy_modules

app = typer.Typer(
    name="gelkit",
    help="Swelling and contraction mechanics of fiber-reinforced hydrogels "
         "(Liu, Stupp & Olvera de la Cruz, Soft Matter 2018). Run a case file: "
         "gelkit run cases/fig2_amax_map.toml",
    no_args_is_help=True,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
    pretty_exceptions_enable=False,
)


def _version(value: bool):
    if value:
        typer.echo(f"gelkit {__version__}")
        raise typer.Exit()


@app.callback()
def _main(version: Annotated[Optional[bool], typer.Option(
        "--version", callback=_version, is_eager=True, help="Print the version and exit.")] = None):
    """gelkit: hydrogel swelling, contraction and fiber-reinforced unit cells."""


def _fail(exc: Exception, code: int) -> typer.Exit:
    typer.echo("\n".join([str(exc), *getattr(exc, "__notes__", ())]), err=True)
    return typer.Exit(code)


CaseArg = Annotated[Path, typer.Argument(help="TOML case file (see README: Case files).",
                                         show_default=False)]


@app.command()
def validate(case: CaseArg):
    """Check a case file without running it: every problem is listed, one per line."""
    defer_unused_numpy_modules()
    from gelkit.runner import load_case

    try:
        c = load_case(case)
    except CaseError as exc:
        raise _fail(exc, 2) from None
    typer.echo(f"{case}: ok (scene {c.sections['scene'][0]!r})")


@app.command()
def run(case: CaseArg,
        out: Annotated[Optional[Path], typer.Option(
            "--out", "-o", help="Output folder (default: runs/<case name>). An earlier gelkit "
                                "run there is replaced; a folder holding anything else is "
                                "refused.")] = None,
        quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress output.")] = False):
    """Run a case file; results, plots and run.json go into one folder."""
    defer_unused_numpy_modules()
    from gelkit.runner import run_case

    try:
        info = run_case(case, out=out, quiet=quiet)
    except CaseError as exc:
        raise _fail(exc, 2) from None
    except GelkitError as exc:
        raise _fail(exc, 128 + exc.signum if isinstance(exc, Interrupted) else 1) from None
    done = "done" if info["status"] == "ok" else info["status"]
    typer.echo(f"{case}: {done} in {info['wall_time_s']:.2f} s -> {info['out']}")
    for key, val in info["summary"].get("headline", {}).items():
        typer.echo(f"  {key}: {val}")
    if info["status"] != "ok":  # a sweep with failed points: its results are written
        typer.echo(f"{case}: {info['error']}", err=True)
        raise typer.Exit(1)


@app.command()
def plugins():
    """List installed plugins with their origin; broken ones are shown with their error."""
    from gelkit import registry

    for row in registry.describe():
        mark = "ok " if row["status"] == "ok" else "ERR"
        typer.echo(f"{mark} {row['section']:<9} {row['name']:<14} {row['origin']:<24} "
                   f"{row['summary']}")


@app.command()
def mesh(case: CaseArg,
         out: Annotated[Optional[Path], typer.Option(
             "--out", "-o", help="Mesh file to write, format by suffix: .vtu (default "
                                 "<case name>_mesh.vtu), .xdmf, .msh (Gmsh 4.1), .vtk (legacy VTK).")] = None):
    """Build the mesh of a case's \\[geometry] section and write it for ParaView (VTU, no extra
    needed) or, through meshio, as XDMF or Gmsh."""
    defer_unused_numpy_modules()
    from gelkit.runner import load_case
    from gelkit.registry import missing_extra

    try:
        c = load_case(case)
        if "geometry" not in c.sections:
            raise CaseError("geometry: this case has no [geometry] section to mesh", file=str(case))
        target = out or Path(f"{case.stem}_mesh.vtu")
        missing = None if target.suffix == ".vtu" else missing_extra(["meshio"])  # VTU: numpy alone
        if missing:
            raise CaseError(f"--out: writing {target.suffix} {missing}", file=str(case))
        from gelkit.meshio_io import FORMATS

        if target.suffix not in (".vtu", *FORMATS):
            raise CaseError(f"--out: unknown mesh format {target.suffix!r} of {target}; choose "
                            f".vtu or one of {', '.join(FORMATS)}", file=str(case))
        _n, cls, params = c.sections["geometry"]
        t0 = time.perf_counter()
        m = cls(params).build()
        from gelkit.meshio_io import write_mesh

        write_mesh(m, target)
    except CaseError as exc:
        raise _fail(exc, 2) from None
    except GelkitError as exc:
        raise _fail(exc, 1) from None
    typer.echo(f"{target}: {m.n_cells} cells, {m.n_points} points "
               f"({time.perf_counter() - t0:.2f} s)")


def main():  # console-script entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
