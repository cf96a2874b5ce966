"""Shared fixtures: writing small case files."""

import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CASES = REPO / "cases"


#: the geometry of :func:`tiny_fiber_cell` (TOML values as written)
TINY_GEOMETRY = {"d": "10.0", "l": "30.0", "L": "30.0", "D_over_d": "3.0", "element": '"hex8"', "level": "0"}


def tiny_fiber_cell(scene: str = "", head: str = "", **geometry: str | None) -> str:
    """The TOML of a small through-fiber ``cell`` case (d = 10 nm, l = L = 30 nm, D/d = 3, hex8
    level 0, constant chi, hex-fe), ending in its [solver] section so that solver keys can be
    appended. ``scene``: lines added to [scene]; ``head``: lines before it (a title);
    ``geometry``: keys replaced (a TOML value) or dropped (None)."""
    keys = {**TINY_GEOMETRY, **geometry}
    lines = "".join(f"{k} = {v}\n" for k, v in keys.items() if v is not None)
    return (f'{head}[scene]\nkind = "cell"\n{scene}[model]\nkind = "constant-chi"\n'
            f'[geometry]\nkind = "fiber-cell"\n{lines}[solver]\nkind = "hex-fe"\n')


@pytest.fixture
def write_case(tmp_path):
    """Write a TOML case from a (dedented) string; returns its path."""

    def _write(text: str, name: str = "case.toml") -> Path:
        path = tmp_path / name
        path.write_text(textwrap.dedent(text))
        return path

    return _write


def assert_stress_and_tangent_are_derivatives(material, H, mu_ref, atol_P=0.0, atol_A=0.0, h=1e-6):
    """A solid material's P = dW/dF and A = dP/dF, checked by central differences in each
    component of H = F - I (rtol 1e-6; absolute floors ``atol_P``, ``atol_A``)."""
    import numpy as np

    P, A = material.first_piola(H, mu_ref), material.tangent(H, mu_ref)
    for k, L in np.ndindex(3, 3):
        dH = np.zeros_like(H)
        dH[k, L] = h
        dW = (material.energy(H + dH, mu_ref) - material.energy(H - dH, mu_ref)) / (2 * h)
        np.testing.assert_allclose(dW, P[k, L], rtol=1e-6, atol=atol_P)
        dP = (material.first_piola(H + dH, mu_ref) - material.first_piola(H - dH, mu_ref)) / (2 * h)
        np.testing.assert_allclose(dP, A[:, :, k, L], rtol=1e-6, atol=atol_A)
    return P, A
