"""The accelerated update: search from the mechanical state shifted by a multiple of the
multiplier correction (an option of :class:`~ddfenics.solve.solver.DDSolver`, ``update="accelerated"``):
half of it without history (points 1-3), twice it for history-dependent data (point 5).

The plain scheme (paper eq. 9-14) searches the data set from z = P_C(y). The accelerated
scheme searches from

    eps~ = eps + 1/2 C^{-1} (sig - sig*),    sig~ = sig + 1/2 C (eps - eps*),

with y = (eps*, sig*) the material state z was projected from; the solver still reports the
true distance d(z, y) of eq. (7)-(8), never the distance from the shifted point.

Derivation. In the whitened coordinates of :class:`~ddfenics.method.metric.Metric`,
zh = (L^T eps, L^{-1} sig)/sqrt2 with C = L L^T, eq. (8) is the Euclidean distance, and the
swap J(a, b) = (b, a) is an orthogonal reflection. J (zh - yh) = (L^{-1}(sig - sig*),
L^T(eps - eps*))/sqrt2 is the image of (C^{-1}(sig - sig*), C(eps - eps*)), so the shift is
z~ = z + 1/2 J (z - y): "half of the strain/stress-swapped difference".

1. The shift stays in the constraint set C_k (eq. 3). Its tangent space is T = {(B v, tau): v = 0 on
   the Dirichlet boundary, tau self-equilibrated}, and by virtual work sum_e w_e tau_e . B_e v
   = 0 for every such pair: compatible strains and self-equilibrated stresses annihilate each
   other. Hence J maps T onto its orthogonal complement N (and N onto T). z = P_C(y) makes
   z - y normal (in N), so J(z - y) is tangent. Concretely: C^{-1}(sig - sig*) = B eta by
   eq. (13), compatible with zero boundary values, and C(eps - eps*) = C(B u - eps*) is
   self-equilibrated by eq. (10); z~ is the state of the displacement u + eta/2.

2. On the elastic data manifold. For data sig = C eps (the metric is the stiffness) the data
   lie on the diagonal Delta = {(a, a)} = the fixed space of J, and C_k n Delta is the
   elastic FE solution z_s. Any y - z_s in Delta is t + J t with t in T, so
   P_C(y) - z_s = t, z - y = -J t, and the manifold projections of the search points are

       plain:        P_Delta(z)  - z_s = (y - z_s)/2,
       accelerated:  P_Delta(z~) - z_s = (y - z_s)/4,

   exactly and point by point (the angle between C and Delta is 45 degrees in every
   direction). For data on Delta the nearest data point depends only on this projection, so
   the staggered iteration decouples: y_{j+1} = nearest datum to z_s + rho (y_j - z_s) with
   rho = 1/2 (plain) or 1/4 (accelerated); on the continuous manifold the error contracts by
   rho per iteration.

3. Why it helps on discrete data. The iteration stops as soon as y is the nearest datum to
   its own search point z_s + rho (y - z_s): a ball of radius (1 - rho)|y - z_s| about it
   must hold no other datum. With data spacing h the assignment can therefore freeze up to
   about h / (1 - rho) from the solution: 2 h for the plain scheme, 4h/3 accelerated. The DD
   error follows the assignment error (|z - z_s| = |y - z_s| / sqrt2 on Delta), so the
   accelerated fixed points are closer to the FE solution. (A full shift, J(z - y) instead of
   1/2 J(z - y), would search from z_s itself in this ideal case; half is the usual choice as
   it stays contractive when the data depart from sig = C eps.)

4. Safeguard. The plain scheme never increases the global distance (both projections are
   optimal). The shifted search gives that up: away from the ideal case (a metric much
   stiffer than the data, say) the assignment can cycle. The solver therefore falls back to
   plain updates (index and convex searches alike), for the rest of the step, after
   :data:`PATIENCE` (:func:`default_patience`: :data:`HISTORY_PATIENCE` for nearest admissible
   data points) accelerated iterations
   without a new smallest step |y_new - y| (or, :class:`Patience`, with most of the points
   that moved back at their state of two iterations before: a cycle); the plain iterations
   then terminate as usual. In the ideal case an accelerated fixed point is
   also a plain one (the empty ball of radius |y - z_s|/2 about z_s + (y - z_s)/2 lies
   inside the one of radius 3|y - z_s|/4 about z_s + (y - z_s)/4), so the fall-back does not
   undo the gain. Progress is the step |y_new - y| (eq. 8 metric), not the global distance:
   a shifted fixed point is not a minimiser of d(z, y), so near it d(z, y) may level off, or
   rise a little, while the states still settle (on the band cylinder at N = 1e4, a = 2, a
   distance-based fall-back fired at iterations 44 and 17 of the first two steps, and the
   plain iterations after it took 56 and 61 more).

5. Soft data: the shift factor a. Take one mode of the linearised iteration: a unit tangent t
   of the constraint set, its normal J t, and a data tangent s = cos(phi) t + sin(phi) J t at
   the angle phi from t (phi = 45 degrees on the elastic manifold above). An error e = alpha s
   of the material state gives P_C: alpha cos(phi) t, z - y: -alpha sin(phi) J t, so

       search point:  alpha (cos(phi) - a sin(phi)) t,
       next error:    rho(a) e,   rho(a) = cos(phi) (cos(phi) - a sin(phi))
                                         = 1/2 + (cos(2 phi) - a sin(2 phi)) / 2.

   a = 0 (plain) gives cos^2(phi), and a = 1/2 and a = 1 on the elastic manifold give 1/4 and
   0, as in point 2. Data much softer than the metric (a plastic tangent D << C along a strain
   controlled mode: tan(phi) ~ D/C) have phi near 0, where rho = 1 - a phi + O(phi^2), against
   cos^2(phi) = 1 - phi^2 for the plain iteration: the soft modes are the slow ones, and the
   shift speeds them up in proportion to a. Over every mode that does not soften
   (0 <= phi <= 90 degrees), min rho = (1 - sqrt(1 + a^2)) / 2, so the iteration is stable for
   all of them if and only if a < 2 sqrt(2) (:data:`MAX_SHIFT`). :data:`HISTORY_SHIFT` = 2
   keeps each of them within |rho| <= (sqrt(5) - 1)/2 = 0.62 and makes the soft ones 4x faster
   than a = 1/2 (the first step of the band cylinder below contracts by about 0.96 per
   iteration at a = 1/2 and 0.88 at a = 2: phi ~ 0.06 for both); the elastic manifold then
   contracts by 1/2 instead of 1/4, which is why data without history (most of it elastic)
   keep :data:`SHIFT` = 1/2. Measured on the Drucker-Prager band cylinder
   of `bench/dd_vs_fe.py` (paper mesh, interpolation k = 8), DD iterations over the 15 steps
   and stress error against Newton FE, a = 0.5, 1, 1.5, 2, 2.5:
   N = 1e5: 129, 86, 79, 69, 92 iterations (errors 0.0037, 0.0026, 0.0015, 0.0013, 0.0051);
   N = 1e4: 394, 349, 318, 224, 247 (0.081, 0.066, 0.051, 0.049, 0.049).

6. Softening data. A softening tangent lies on the other side of t: phi < 0, and
   rho(a) = cos^2(phi) (1 + a |tan(phi)|), which exceeds 1 for every mode with |tan(phi)| < a.
   The plain iteration (cos^2(phi) < 1) stays stable; a shift makes the mildly softening modes
   grow, the more so the larger it is, until the safeguard falls back. Softening problems
   should keep a small shift (the localise case of workflows/inelastic_cylinder.py uses
   :data:`SHIFT`; its figures are in that script's docstring).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .metric import Metric, metric_rows

#: the material-state updates of :class:`~ddfenics.solve.solver.DDSolver`
UPDATES = ("plain", "accelerated")


def default_update(has_history: bool) -> str:
    """The update :class:`~ddfenics.solve.solver.DDSolver` uses when none is given: accelerated for
    history-dependent problems, plain otherwise. Measured on the cyclic benchmark
    (bench/dd_cyclic.py, band cylinder, every point's path in the data): the nearest admissible
    data point with plain updates stops in a fixed point 0.08-0.11 away from FE from the
    first plastic step on; with the accelerated update (a = :data:`HISTORY_SHIFT`) it is exact
    at every step, in 32 iterations over 18 steps."""
    return "accelerated" if has_history else "plain"

class Patience(NamedTuple):
    """The safeguard's rule (point 4): plain updates take over after ``iterations`` accelerated
    iterations in a row without progress: without a new smallest step |y_new - y| of the load
    step, or with more than the fraction ``cycle`` of the points that moved back at the state
    they held two iterations before (1: never by that test)."""

    iterations: int
    cycle: float = 1.0


#: the safeguard's rule without history, and with interpolated history-dependent states
PATIENCE = Patience(10)
#: the rule for history-dependent data searched for the nearest admissible data point
#: (:func:`default_patience`). Near its fixed point the accelerated assignment of sparse data
#: cycles: the points that move return to the state they held two iterations before, while
#: the step stays within a few per cent of its smallest value and now and then sets a new
#: record by 1-2 % (on the cyclic benchmark's band cylinder, coarse mesh, 30 % of the paths:
#: 200 points moving for 5-8 iterations per step, 80-93 % of them back to their state of two
#: iterations before). Where the accelerated iteration still converges, the share is lower
#: (bench/dd_vs_fe.py, paper mesh, N = 1e5, the first plastic step: 53 iterations to the exact
#: solution, 3-35 % of the moved points back; records by 1-5 % an iteration, so that a rule
#: on the size of the record would end it early, 0.136 from FE instead of exact). Measured on
#: the cyclic benchmark (bench/dd_cyclic.py, defaults):
#:
#: * 3 iterations instead of 10 take 36-48 % fewer iterations with 10 % and 30 % of the paths
#:   (block 240 and 189 against 376 and 306, band 277 and 237 against 456 and 405), final
#:   stress errors within 10 % of each other, and keep the exact answer with all paths (25 and
#:   32 iterations either way);
#: * the cycle test (a cycle: more than 3/4 of the moved points back) takes 16-29 % fewer
#:   iterations again over the eight sparse cases of the coarse meshes (band unload-reload
#:   303 -> 256 and 239 -> 191 at 10 % and 30 %, reversal 264 -> 202 and 250 -> 178; block
#:   232 -> 190, 189 -> 147, 188 -> 155, 169 -> 128) and 13-25 % on the paper mesh (374 -> 322,
#:   330 -> 282, 373 -> 303, 332 -> 271, 294 -> 249, 267 -> 201, 271 -> 217, 270 -> 199), with
#:   final errors within 5 % but in the block's reversal (0.34 -> 0.47 and 0.17 -> 0.19 on the
#:   coarse mesh; 1/2 instead of 3/4: 0.49 and 0.29), and on bench/dd_vs_fe.py (paper mesh,
#:   nearest points) 243 -> 200 and 257 -> 203 iterations at N = 1e3 and 1e4 (errors 0.144 and
#:   0.093 against 0.144 and 0.089), 67 and exact at 1e5 as before.
#: Interpolated states need the longer patience: with 3, bench/dd_vs_fe.py (paper mesh, k = 8)
#: took 600 and 398 iterations instead of 272 and 224 at N = 1e3 and 1e4, and ended farther
#: from FE (0.088 and 0.052 against 0.083 and 0.049).
HISTORY_PATIENCE = Patience(3, 0.75)


def default_patience(has_history: bool, interpolated: bool) -> Patience:
    """The safeguard's rule (point 4) :class:`~ddfenics.solve.solver.DDSolver` uses:
    :data:`HISTORY_PATIENCE` for history-dependent problems with nearest admissible data
    points, :data:`PATIENCE` otherwise."""
    return HISTORY_PATIENCE if has_history and not interpolated else PATIENCE

#: the shift factor a of z~ = z + a J(z - y) for data without history (point 2: rho = 1/4 on
#: the elastic manifold)
SHIFT = 0.5

#: the shift factor for history-dependent data, whose plastic modes are soft (point 5)
HISTORY_SHIFT = 2.0

#: the largest stable shift factor over every mode (point 5): 2 sqrt(2)
MAX_SHIFT = 2.0 * np.sqrt(2.0)


def checked_shift(a: float, name: str = "shift", *, allow_zero: bool = False) -> float:
    """``a`` as a float if it is a stable shift factor, 0 < a < :data:`MAX_SHIFT` (or 0, meaning
    none, with ``allow_zero``); otherwise a ValueError naming ``name`` (point 5)."""
    a = float(a)
    if not ((0.0 <= a if allow_zero else 0.0 < a) and a < MAX_SHIFT):
        low = "[0" if allow_zero else "(0"
        raise ValueError(f"{name} must lie in {low}, 2 sqrt(2) = {MAX_SHIFT:.4f}) (beyond, some modes of the "
                         f"iteration diverge; ddfenics.method.accelerated, point 5), got {a}")
    return a


def shifted_state(eps: np.ndarray, sig: np.ndarray, eps_star: np.ndarray, sig_star: np.ndarray,
                  metrics: Sequence[Metric], point_region: np.ndarray, *, factor: float = SHIFT
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(eps~, sig~) = (eps + a C^{-1}(sig - sig*), sig + a C(eps - eps*)), i.e. z + a J(z - y),
    each material point with its region's metric (``metrics[point_region[e]]``), a = ``factor``
    (:data:`SHIFT` without history, :data:`HISTORY_SHIFT` with it; point 5)."""
    de = eps - eps_star
    ds = sig - sig_star
    eps_t = np.empty_like(eps)
    sig_t = np.empty_like(sig)
    for m, sel in metric_rows(metrics, point_region):
        eps_t[sel] = eps[sel] + factor * ds[sel] @ m.C_inv.T
        sig_t[sel] = sig[sel] + factor * de[sel] @ m.C.T
    return eps_t, sig_t
