"""The accelerated update: search from the mechanical state shifted by half the multiplier
correction (an option of :class:`~ddfenics.solver.DDSolver`, ``update="accelerated"``).

The plain scheme (paper eq. 9-14) searches the data set from z = P_C(y). The accelerated
scheme searches from

    eps~ = eps + 1/2 C^{-1} (sig - sig*),    sig~ = sig + 1/2 C (eps - eps*),

with y = (eps*, sig*) the material state z was projected from; the solver still reports the
true distance d(z, y) of eq. (7)-(8), never the distance from the shifted point.

Derivation. In the whitened coordinates of :class:`~ddfenics.metric.Metric`,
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
   plain updates (index and convex searches alike), for the rest of the step, after :data:`PATIENCE` accelerated iterations
   without a new lowest global distance d(z, y_new); the plain iterations then terminate as
   usual. In the ideal case an accelerated fixed point is also a plain one (the empty ball
   of radius |y - z_s|/2 about z_s + (y - z_s)/2 lies inside the one of radius 3|y - z_s|/4
   about z_s + (y - z_s)/4), so the fall-back does not undo the gain.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .metric import Metric

#: the material-state updates of :class:`~ddfenics.solver.DDSolver`
UPDATES = ("plain", "accelerated")

#: accelerated iterations without a new lowest global distance before plain updates take over
PATIENCE = 10


def shifted_state(eps: np.ndarray, sig: np.ndarray, eps_star: np.ndarray, sig_star: np.ndarray,
                  metrics: Sequence[Metric], point_region: np.ndarray, *, factor: float = 0.5
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(eps~, sig~) = (eps + a C^{-1}(sig - sig*), sig + a C(eps - eps*)), i.e. z + a J(z - y),
    each material point with its region's metric (``metrics[point_region[e]]``); the
    accelerated update searches from ``factor`` a = 1/2."""
    de = eps - eps_star
    ds = sig - sig_star
    eps_t = np.empty_like(eps)
    sig_t = np.empty_like(sig)
    for r, m in enumerate(metrics):
        sel = point_region == r
        eps_t[sel] = eps[sel] + factor * ds[sel] @ m.C_inv.T
        sig_t[sel] = sig[sel] + factor * de[sel] @ m.C.T
    return eps_t, sig_t
