"""The FE solver's view of the hex basis: re-exported from :mod:`gelkit_builtins.lagrange`.

The Lagrange hexahedra (shape functions, Gauss rules) live below both the geometry and the
solver; this module keeps the solver's layer name (``elements`` -> ``material`` -> ...).
"""

from gelkit_builtins.lagrange import ELEMENTS, HEX8, HEX27, Element, element_for, gauss_hex

__all__ = ["ELEMENTS", "HEX8", "HEX27", "Element", "element_for", "gauss_hex"]
