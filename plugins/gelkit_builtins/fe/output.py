"""File output of the FE solver, attached to the Newton loop's ``after_step`` hook.

Per run (through :class:`gelkit.output.RunContext`):
- ``NAME.csv``: step, stimulus, alpha_perp, alpha_par, A, mean phi, Newton and Krylov
  iterations, time; rewritten after every step (a crashed run keeps its finished steps);
- ``NAME.pvd`` + ``NAME/NAME_<k>.vtu`` per step (binary, zlib-compressed, via
  :mod:`gelkit.vtkio`), read by ParaView and meshio. The PVD's time values are the stimulus
  (chi, or T in K for the PEO model); each step file repeats it as field data ``TimeValue`` and
  ``stimulus_<name>[_<unit>]`` and names it in ``gelkit_metadata`` (``time_axis``,
  ``stimulus``, ``stimulus_unit``, ``units``). Point ``displacement`` (nm, the active vector);
  cell averages ``polymer_fraction``, ``J``, ``cauchy_stress`` (kT/v, 9 components XX ... ZZ,
  the active tensor), ``sigma_zz`` (kT/v) and the scaled stresses the plots show,
  ``cauchy_stress_over_nv_vm`` and ``sigma_zz_over_nv_vm`` (sigma / (Nv/V_m), in kT/v), for an
  elastic fiber ``fiber_strain_energy`` (kT/v; its cells also carry the fiber's J and stress, the
  cell set ``fiber_body`` names them); the mesh's named sets. Field data: step, alpha_perp, alpha_par, A and the cell's provenance. The
  PVD is rewritten after each step;
- ``output_part = "whole"`` writes an eighth-cell solution on the whole cell, mirrored by
  gelkit (:mod:`gelkit_builtins.geometry.mirror`: vectors and tensors reflected); ``"eighth"``
  the eighth x, y, z >= 0 of a whole-cell solution;
- ``formats``: the series again through meshio when the run ends, ``"xdmf"`` (``NAME.xdmf`` +
  ``NAME.h5``, one file for a long time series) and ``"msh"`` (``NAME.msh``, Gmsh 4.1, the
  final state);
- the solver statistics (mesh, timings, iterations) under ``records['fe']`` of run.json.
With ``run=None`` nothing is written.
"""

from __future__ import annotations

from pathlib import Path

from gelkit_builtins.labels import stimulus_unit

CSV_COLUMNS = ("step", "stimulus", "alpha_perp", "alpha_par", "A", "mean_phi", "newton_iterations",
               "krylov_iterations", "time", "residual", "alpha_perp_y", "t", "stability", "min_eigenvalue")
UNITS = {"displacement": "nm", "cauchy_stress": "kT/v", "sigma_zz": "kT/v",
         "cauchy_stress_over_nv_vm": "kT/v per Nv/V_m (sigma / (Nv/V_m))",
         "sigma_zz_over_nv_vm": "kT/v per Nv/V_m (sigma / (Nv/V_m))",
         "J": "1 (volume ratio to the reference gel)", "polymer_fraction": "1",
         "fiber_strain_energy": "kT/v (per reference volume)"}


def part_map(mesh, output_part):
    """The field map of ``output_part`` (None: the solved mesh as it is)."""
    solved = mesh.info.get("part", "whole")
    if output_part is None or output_part == solved:
        return None
    from gelkit_builtins.geometry import mirror

    return mirror.EighthToWhole(mesh) if output_part == "whole" else mirror.WholeToEighth(mesh)


class FEOutput:
    def __init__(self, run, mesh, name: str = "cell", vtu: bool = True, *, model=None,
                 nv_vm: float | None = None, output_part: str | None = None, formats=()):
        self.run, self.name, self.vtu = run, name, vtu
        self.nv_vm, self.formats = nv_vm, tuple(formats)
        self.stimulus = getattr(model, "stimulus", "stimulus")
        self.unit = stimulus_unit(model)
        self.map = part_map(mesh, output_part)
        self.mesh = mesh if self.map is None else self.map.mesh
        self.rows: list[dict] = []
        self.pvd = None
        if run is not None and getattr(run, "out", None) is not None and vtu:
            from gelkit.vtkio import PVDWriter

            label = f"stimulus {self.stimulus} ({self.unit or 'dimensionless'})"
            self.pvd = PVDWriter(run.path(f"{name}.pvd"), time_label=label)

    @classmethod
    def for_run(cls, run, mesh, name: str = "cell", vtu: bool = True, **kw):
        return cls(run, mesh, name, vtu, **kw)

    def __repr__(self):
        return (f"FEOutput({self.name!r}, {self.mesh.info.get('part', '?')} cell, "
                f"time = {self.stimulus}{' in ' + self.unit if self.unit else ''}, "
                f"formats = {('vtu',) + self.formats})")

    def fields(self, u, cell_fields):
        """(point data, cell data) of one step on the output mesh."""
        sig = cell_fields["cauchy_stress"]
        point = {"displacement": ("vector", u.reshape(-1, 3))}
        cell = {"polymer_fraction": ("scalar", cell_fields["polymer_fraction"]),
                "J": ("scalar", cell_fields["J"]), "cauchy_stress": ("tensor", sig),
                "sigma_zz": ("scalar", sig[:, 2, 2])}
        if "fiber_strain_energy" in cell_fields:        # an elastic fiber
            cell["fiber_strain_energy"] = ("scalar", cell_fields["fiber_strain_energy"])
        if self.nv_vm:
            cell["cauchy_stress_over_nv_vm"] = ("tensor", sig / self.nv_vm)
            cell["sigma_zz_over_nv_vm"] = ("scalar", sig[:, 2, 2] / self.nv_vm)
        m = self.map
        pd = {k: v if m is None else m.point(v, kind) for k, (kind, v) in point.items()}
        cd = {k: v if m is None else m.cell(v, kind) for k, (kind, v) in cell.items()}
        cd = {k: v.reshape(len(v), 9) if v.ndim == 3 else v for k, v in cd.items()}
        return pd, cd

    def after_step(self, record, u, state):
        self.rows.append(record)
        if self.run is None:
            return
        self.run.write_csv(f"{self.name}.csv", {k: [r[k] for r in self.rows] for k in CSV_COLUMNS})
        if hasattr(self.run, "status"):
            self.run.status(step=record["step"], stimulus=record["stimulus"])
        if self.pvd is not None:
            s = record["stimulus"]
            pd, cd = self.fields(u, state["assembler"].cell_fields(u, s))
            stim_key = f"stimulus_{self.stimulus}" + (f"_{self.unit}" if self.unit else "")
            vtu = self.pvd.write_step(
                s, self.mesh, point_data=pd, cell_data=cd,
                field_data={**{k: record[k] for k in ("step", "alpha_perp", "alpha_par", "A")},
                            stim_key: s, **({"nv_vm": self.nv_vm} if self.nv_vm else {})},
                metadata={"stimulus": self.stimulus, "stimulus_unit": self.unit,
                          "units": {k: UNITS[k] for k in (*pd, *cd) if k in UNITS}},
                active={"vectors": "displacement", "tensors": "cauchy_stress"})
            files = getattr(self.run, "files", None)
            if files is not None:
                files.extend([f"{self.name}.pvd", Path(vtu).relative_to(Path(self.run.out).resolve()).as_posix()
                              if Path(vtu).is_absolute() else str(vtu)])

    def finish(self, stats, records):
        if self.run is None:
            return
        self.run.record("fe", stats)
        if self.pvd is not None and self.pvd.datasets and self.formats:
            from gelkit.meshio_io import convert_series

            written = convert_series(self.pvd, self.formats)
            files = getattr(self.run, "files", None)
            if files is not None:
                files.extend(Path(p).name for p in written)
