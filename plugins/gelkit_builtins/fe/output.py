"""File output of the FE solver, attached to the Newton loop's ``after_step`` hook.

Per run (through :class:`gelkit.output.RunContext`):
- ``NAME.csv``: step, stimulus, alpha_perp, alpha_par, A, mean phi, Newton and Krylov
  iterations, time; rewritten after every step (a crashed run keeps its finished steps);
- ``NAME.pvd`` + ``NAME/NAME_<k>.vtu`` per step (binary, zlib-compressed, via
  :mod:`gelkit.vtkio`): point ``displacement``; cell averages ``polymer_fraction``, ``J``,
  ``cauchy_stress`` (9 components, row-major), ``sigma_zz``; the mesh's named sets. The PVD is
  rewritten after each step;
- the solver statistics (mesh, timings, iterations) under ``records['fe']`` of run.json.
With ``run=None`` nothing is written.
"""

from __future__ import annotations

CSV_COLUMNS = ("step", "stimulus", "alpha_perp", "alpha_par", "A", "mean_phi", "newton_iterations",
               "krylov_iterations", "time", "residual", "alpha_perp_y", "t", "stability", "min_eigenvalue")


class FEOutput:
    def __init__(self, run, mesh, name: str = "cell", vtu: bool = True):
        self.run, self.mesh, self.name, self.vtu = run, mesh, name, vtu
        self.rows: list[dict] = []
        self.pvd = None
        if run is not None and getattr(run, "out", None) is not None and vtu:
            from gelkit.vtkio import PVDWriter

            self.pvd = PVDWriter(run.path(f"{name}.pvd"))

    @classmethod
    def for_run(cls, run, mesh, name: str = "cell", vtu: bool = True):
        return cls(run, mesh, name, vtu)

    def after_step(self, record, u, state):
        self.rows.append(record)
        if self.run is None:
            return
        self.run.write_csv(f"{self.name}.csv", {k: [r[k] for r in self.rows] for k in CSV_COLUMNS})
        if hasattr(self.run, "status"):
            self.run.status(step=record["step"], stimulus=record["stimulus"])
        if self.pvd is not None:
            fields = state["assembler"].cell_fields(u, record["stimulus"])
            sig = fields["cauchy_stress"]
            vtu = self.pvd.write_step(
                record["stimulus"], self.mesh,
                point_data={"displacement": u.reshape(-1, 3)},
                cell_data={"polymer_fraction": fields["polymer_fraction"], "J": fields["J"],
                           "cauchy_stress": sig.reshape(len(sig), 9), "sigma_zz": sig[:, 2, 2]},
                field_data={k: record[k] for k in ("step", "alpha_perp", "alpha_par", "A")})
            files = getattr(self.run, "files", None)
            if files is not None:
                from pathlib import Path

                files.extend([f"{self.name}.pvd", Path(vtu).relative_to(Path(self.run.out).resolve()).as_posix()
                              if Path(vtu).is_absolute() else str(vtu)])

    def finish(self, stats, records):
        if self.run is not None:
            self.run.record("fe", stats)
