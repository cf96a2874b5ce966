"""The measured error in A of the meshes the shipped studies use, as text printed with a cell
result (a table kept by hand from the convergence cases).
"""

from __future__ import annotations

import math


#: Measured error in A of the meshes the shipped studies use, against the Richardson reference of
#: the convergence cases (convergence_fig5_Dd3.toml: through fiber D/d = 3, L = l = 30 nm;
#: convergence_fig7_ld20.toml: capped l/d = 20, L/l = 2, D = 40 nm; issue 5). Keyed by
#: (fiber, element, formulation, level, n_arc); n_arc None is fiber-cell's default (2).
MEASURED_ERROR_A = {
    ("through", "hex27", "full", 0, None): (1.3e-5, "through fiber D/d = 3"),
    ("through", "hex27", "full", 1, None): (1.0e-6, "through fiber D/d = 3"),
    ("through", "hex27", "mixed", 0, None): (2.4e-6, "through fiber D/d = 3"),
    ("through", "hex27", "mixed", 1, None): (1.5e-7, "through fiber D/d = 3"),
    ("through", "hex8", "mixed", 1, None): (3.3e-4, "through fiber D/d = 3"),
    ("through", "hex8", "mixed", 2, None): (8.2e-5, "through fiber D/d = 3"),
    ("capped", "hex8", "mixed", 0, None): (3.5e-3, "capped l/d = 20, L/l = 2, D = 40 nm"),
    ("capped", "hex8", "mixed", 1, None): (8.2e-4, "capped l/d = 20, L/l = 2, D = 40 nm"),
    ("capped", "hex8", "mixed", 2, None): (2.0e-4, "capped l/d = 20, L/l = 2, D = 40 nm"),
    ("capped", "hex27", "full", 0, None): (9.8e-4, "capped l/d = 20, L/l = 2, D = 40 nm"),
    ("capped", "hex27", "mixed", 0, None): (3.3e-5, "capped l/d = 20, L/l = 2, D = 40 nm"),
    ("capped", "hex8", "mixed", 2, 1): (8.0e-4, "capped l/d = 20, L/l = 2, D = 40 nm"),
    ("capped", "hex8", "mixed", 3, 1): (2.0e-4, "capped l/d = 20, L/l = 2, D = 40 nm"),
    ("capped", "hex27", "full", 1, 1): (9.8e-4, "capped l/d = 20, L/l = 2, D = 40 nm"),
    ("capped", "hex27", "mixed", 0, 1): (7.3e-4, "capped l/d = 20, L/l = 2, D = 40 nm"),
    ("capped", "hex27", "mixed", 1, 1): (3.1e-5, "capped l/d = 20, L/l = 2, D = 40 nm"),
    ("capped", "hex27", "mixed", 2, 1): (1.2e-6, "capped l/d = 20, L/l = 2, D = 40 nm"),
    ("capped", "hex27", "mixed", "refine 3", 1): (4.7e-6, "capped l/d = 20, L/l = 2, D = 40 nm"),
    ("capped", "hex27", "full", "refine 3", 1): (3.8e-4, "capped l/d = 20, L/l = 2, D = 40 nm"),
    ("capped", "hex27", "full", 2, 1): (1.8e-4, "capped l/d = 20, L/l = 2, D = 40 nm"),
}
#: the capped reference: A = 1.2555179 +- 1.2e-6 (hex27 Q2/P1, n_arc = 1, refine 1, 2, 3, 4:
#: 1.2562494, 1.2555491, 1.2555226, 1.2555191, observed orders 4.54 and 4.66). The hex8 Q1/P0
#: family (levels 0-3, orders 2.09 and 2.13) extrapolates to 1.255536 +- 1.8e-4 and full hex27
#: (refine 1-4, orders 1.00 and 2.07: not yet asymptotic) to 1.25545 +- 2.5e-4, both consistent.
#: The entries of the default n_arc = 2 meshes are single runs against this reference (mixed
#: elements with the network's -ln J at the Gauss points; the full-integration entries did not
#: change with it).


def error_note(geometry, solver) -> str:
    """The measured error in A of a cell's mesh and formulation, as text printed with the result
    ("not measured" for meshes the convergence cases did not cover: run scene convergence)."""
    g, s = getattr(geometry, "params", None), getattr(solver, "params", None)
    try:
        D, L, d, l = g.lengths()
        fiber = "through" if math.isclose(L, l, rel_tol=1e-12) else "capped"
        element = g.element
        from gelkit_builtins.fe.solver import resolve_formulation

        form = resolve_formulation(s.formulation, 27 if element == "hex27" else 8)
        m = g.factor()
        level = m.bit_length() - 1 if m & (m - 1) == 0 else None   # refine 2**k is level k
        key = (fiber, element, form, level if level is not None else f"refine {m}", g.n_arc)
    except AttributeError:
        return "not measured (not a fiber-cell / hex-fe case); run scene convergence"
    where_mesh = f"{element}-{form} " + (f"level {level}" if level is not None else f"refine {m}")
    if key not in MEASURED_ERROR_A:
        return f"not measured for {where_mesh} on a {fiber} cell; run scene convergence on it"
    err, where = MEASURED_ERROR_A[key]
    return f"|dA| ~ {err:.1e} ({where_mesh}, measured on the {where} cell)"
