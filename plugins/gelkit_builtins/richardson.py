"""Richardson extrapolation of a quantity computed on a sequence of refined meshes.

Each level halves every element (h_k = h_0 / 2^k); subdivision factors m instead give
h = h_0 / m (m = 1, 2, 3, 4: four meshes for the cost of level 2). For the last three meshes
Q_0, Q_1, Q_2 on h_0 > h_1 > h_2 the observed
order p solves

    (Q_0 - Q_1) / (Q_1 - Q_2) = (h_0^p - h_1^p) / (h_1^p - h_2^p)

(p = log2 of the left side when every level halves the elements), and the extrapolated value
is Q_inf = Q_2 + (Q_2 - Q_1) / ((h_1/h_2)^p - 1). The order is trusted only when the two
differences have the same sign and 0.5 <= p <= 10; otherwise (or with only two levels) the
nominal order of the element is used (2 for hex8, 4 for hex27 on these smooth fields) and the
result is flagged. The uncertainty of Q_inf is taken as the size of its last correction,
|Q_inf - Q_2|.
"""

from __future__ import annotations

import math

import numpy as np


def observed_order(q, h) -> float:
    """Order p of Q(h) = Q_inf + C h**p through three values on meshes h[0] > h[1] > h[2].

    Solves (Q0 - Q1) / (Q1 - Q2) = (h0**p - h1**p) / (h1**p - h2**p); the right side increases
    monotonically from 0 to infinity over all real p, so the root is unique. With a constant ratio
    r = h0/h1 = h1/h2 it is p = log((Q0 - Q1) / (Q1 - Q2)) / log(r). nan when the two differences
    differ in sign or one vanishes (no such p exists).
    """
    (q0, q1, q2), (h0, h1, h2) = q, h
    a, b = q0 - q1, q1 - q2
    if not (a * b > 0):
        return math.nan
    target = math.log(a / b)
    s0, s1 = math.log(h0 / h1), math.log(h1 / h2)
    if math.isclose(s0, s1, rel_tol=1e-12):
        return target / s1
    from scipy.optimize import brentq

    def excess(p):  # log of the right side (divided by h2**p) minus the target; increasing in p
        ratio = s0 / s1 if p == 0.0 else math.expm1(p * s0) / math.expm1(p * s1)
        return p * s1 + math.log(ratio) - target

    lo, hi = -1.0, 1.0
    while excess(lo) > 0 and lo > -100:
        lo *= 2.0
    while excess(hi) < 0 and hi < 100:
        hi *= 2.0
    if excess(lo) > 0 or excess(hi) < 0:
        return math.nan
    return float(brentq(excess, lo, hi, xtol=1e-12))


def richardson(values, h=None, nominal: float = 2.0) -> dict:
    """Richardson extrapolation of values on a sequence of refined meshes of sizes ``h``.

    ``h`` defaults to 1, 1/2, 1/4, ... (each level halves every element); any decreasing sizes
    work, e.g. h = 1/m for subdivision factors m = 1, 2, 3, 4. Returns order (observed from the
    last three values, else ``nominal``), orders (every consecutive triple), the extrapolated
    value, its uncertainty |Q_inf - Q_last| and a flag ``observed`` (False when the nominal order
    had to be used). A constant sequence (to 1e-14) is exact: order nan, uncertainty 0.
    """
    q = np.asarray(values, dtype=float)
    h = 0.5 ** np.arange(q.size) if h is None else np.asarray(h, dtype=float)
    if h.shape != q.shape or np.any(np.diff(h) >= 0) or np.any(h <= 0):
        raise ValueError(f"richardson needs one positive, decreasing mesh size per value "
                         f"(got h = {h.tolist()} for {q.size} values)")
    out = {"n": int(q.size), "orders": [], "order": math.nan, "observed": False,
           "value": float(q[-1]) if q.size else math.nan, "uncertainty": math.nan, "note": ""}
    if q.size == 0:
        out["note"] = "no values"
        return out
    dq = np.diff(q)
    scale = max(1.0, float(np.abs(q).max()))
    if q.size >= 2 and np.all(np.abs(dq) <= 1e-14 * scale):
        out.update(uncertainty=0.0, note="constant on every level (exact)")
        return out
    if q.size < 2:
        out["note"] = "one level: no estimate"
        return out
    out["orders"] = [observed_order(q[i:i + 3], h[i:i + 3]) for i in range(q.size - 2)]
    p = out["orders"][-1] if out["orders"] else math.nan
    if math.isfinite(p) and 0.5 <= p <= 10.0:
        out["observed"] = True
    else:
        out["note"] = (f"observed order {p:.3g} unusable; nominal order {nominal:g} used"
                       if out["orders"] else f"two levels; nominal order {nominal:g} used")
        p = nominal
    out["order"] = float(p)
    corr = dq[-1] / ((h[-2] / h[-1]) ** p - 1.0)
    out["value"] = float(q[-1] + corr)
    out["uncertainty"] = float(abs(corr))
    return out
