"""Start-up of gelkit's own processes (the command line and a sweep's worker processes): what
they load before the first case is read. Imports nothing heavy itself."""

from __future__ import annotations

import sys

#: numpy submodules that numpy loads on first use and that a run does not use, but which
#: SciPy's array-API layer touches when scipy is imported (it copies every public numpy
#: attribute): numpy.f2py brings in charset_normalizer, numpy.testing brings in unittest.
#: (numpy.random, numpy.ma and numpy.polynomial are used: scipy, np.unique, Gauss points.)
_DEFERRED_NUMPY = ("f2py", "testing", "ctypeslib")


def defer_unused_numpy_modules() -> None:
    """Make the numpy submodules of :data:`_DEFERRED_NUMPY` load on their first use instead of
    when scipy is imported (about a tenth of a small run's CPU time). Each becomes a module
    object whose code runs the moment anything reads one of its attributes
    (``importlib.util.LazyLoader``), so whatever uses them (matplotlib uses numpy.ma) gets the
    real module. Called by gelkit's own processes (the command line, a sweep's workers) before
    they import scipy; a process that has imported scipy already is left as it is."""
    if "scipy" in sys.modules:
        return
    import importlib.util

    import numpy

    for name in _DEFERRED_NUMPY:
        full = f"numpy.{name}"
        if full in sys.modules or name in vars(numpy):
            continue
        spec = importlib.util.find_spec(full)
        if spec is None or spec.loader is None:
            continue
        spec.loader = importlib.util.LazyLoader(spec.loader)
        module = importlib.util.module_from_spec(spec)
        sys.modules[full] = module
        spec.loader.exec_module(module)
        setattr(numpy, name, module)
