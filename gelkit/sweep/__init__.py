"""Parameter sweeps: any case field over lists or ranges, products or zips, in parallel.

A ``[sweep]`` section names dotted case fields (``"geometry.D_over_d"``) and their values.
Every point is validated before anything runs. Points run in worker processes (default: one
per core) or on a Dask cluster; each point's result is written as soon as it finishes, in
``points/<index>-<hash>/``, so an interrupted sweep loses nothing and a rerun skips finished
points whose inputs (the hash of the point's resolved case) are unchanged. Folders of points
whose inputs changed are moved to ``points/stale/``, never deleted.
``[sweep.refine]`` then maximises (or minimises) one output over one swept field by a bounded
scalar search in each group of the other fields, starting from the best grid point; its points
are ``points/refine-<hash>/`` and are reused by a rerun too. Several searches (the maximum of A
and the minimum of alpha_perp, say) are ``[[sweep.refine]]`` tables; they run side by side.

SIGTERM or Ctrl-C ends the run with :class:`SweepInterrupted` (one line: how many points finished;
a rerun resumes).

The package has one module per job: ``spec`` (the section, point expansion and validation),
``store`` (per-point folders, resume, set-aside), ``executors`` (process pool, serial, Dask,
signals, thread pinning), ``search`` (the bounded extremum search, free of executors) and ``run``
(the orchestration).
"""

from gelkit.sweep.executors import (THREAD_VARS, Executor, SweepInterrupted, usable_cores,
                                    worker_thread_env)
from gelkit.sweep.run import run_sweep, scalars, write_sweep_outputs
from gelkit.sweep.search import Extremum, find_extremum
from gelkit.sweep.spec import (Refine, SweepSpec, apply, expand, parse_spec,
                               point_hash, validate_points)
from gelkit.sweep.store import POINTS, REFINE, RESULT, STALE, finished, run_point, set_aside

__all__ = ["Executor", "Extremum", "POINTS", "REFINE", "RESULT", "Refine", "STALE", "SweepInterrupted",
           "SweepSpec", "THREAD_VARS", "apply", "expand", "find_extremum", "finished", "parse_spec",
           "point_hash", "run_point", "run_sweep", "scalars", "set_aside", "usable_cores",
           "validate_points", "worker_thread_env", "write_sweep_outputs"]
