"""One DEM step at a time: spin-free cell deformation, stress servo, energy accounts.

Runs inside YADE. The cell is deformed through ``O.cell.velGrad`` with a *symmetric*
velocity gradient L = D (pure, spin-free deformation). Each component of D is either given
(strain control) or computed by a servo that drives the stress component to a target
(stress control), from the Love-Weber stress of eq. (21) (``utils.getStress``, which sums
f (x) l over contacts with l joining particle centroids, clump centroids for clumps) and the
affine tangent stiffness of ``utils.getStressAndTangent`` (Kruyt & Rothenburg).

Strain is the time integral of D, read back from the cell's transformation F at every step,
``d eps = sym((F_{n+1} - F_n) F_n^-1)`` (exact for YADE's update F += dt L F): it is the
logarithmic strain for coaxial paths and equals the small strain (F + F^T)/2 - I to first
order. The work done on the cell is summed here, step by step, with the trapezoidal rule,
``dW = V (sig_n + sig_{n+1})/2 : d eps``, since YADE does not account it under velGrad
control (stack facts). The other energies come from YADE's energy tracker
(``O.trackEnergy``): elastic energy of the contacts (eq. 22), frictional dissipation
(eq. 24, ``plastDissip``), numerical (Cundall) damping (``nonviscDamp``) and kinetic energy.
Per-unit-volume accounts divide each step's increment by the current volume.

All quantities are SI here (Pa, J, J/m^3); the response writer converts to the job's units.
"""

import math

import numpy as np
from yade import Matrix3, O, utils

S2 = math.sqrt(2.0)
HS2 = S2 / 2.0
# (row, col) of the Mandel components xx, yy, zz, yz, xz, xy
_IJ = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))


class Diverged(RuntimeError):
    """The DEM state blew up (NaN, exploding kinetic energy or stress, collapsed cell)."""


def mandel(M: Matrix3) -> list[float]:
    """Mandel vector (list of 6 floats) of the symmetric part of a Matrix3."""
    return [M[0, 0], M[1, 1], M[2, 2], HS2 * (M[1, 2] + M[2, 1]),
            HS2 * (M[0, 2] + M[2, 0]), HS2 * (M[0, 1] + M[1, 0])]


def matrix(v: list[float]) -> Matrix3:
    """Symmetric Matrix3 of a Mandel vector."""
    a, b, c = v[3] / S2, v[4] / S2, v[5] / S2
    return Matrix3(v[0], c, b, c, v[1], a, b, a, v[2])


def asymmetry(M: Matrix3) -> float:
    """|skew(M)| / |M| (Frobenius): 0 for a symmetric stress (moment equilibrium)."""
    skew = sum((M[i, j] - M[j, i]) ** 2 for i, j in ((0, 1), (0, 2), (1, 2))) * 0.5
    norm = sum(M[i, j] ** 2 for i in range(3) for j in range(3))
    return math.sqrt(skew / norm) if norm > 0 else 0.0


def tangent_mandel() -> np.ndarray:
    """Affine tangent stiffness (6x6 numpy array) in Mandel notation, from YADE's Voigt one.

    ``getStressAndTangent(symmetry=True)`` fills the upper triangle of the Voigt matrix
    (engineering shear strain); Mandel is W C W with W = diag(1, 1, 1, √2, √2, √2).
    """
    _, cv = utils.getStressAndTangent(symmetry=True)
    c = np.array([[cv[i][j] for j in range(6)] for i in range(6)], dtype=float)
    c = np.triu(c) + np.triu(c, 1).T
    w = np.array([1.0, 1.0, 1.0, S2, S2, S2])
    return c * np.outer(w, w)


def energy_value(key: str) -> float:
    """Value of an energy of YADE's tracker (0 if it never appeared)."""
    try:
        return O.energy[key]
    except KeyError:
        return 0.0


def contact_free_energy() -> float:
    """Elastic energy stored in the contacts, eq. (22) times V: sum ½(|fn|²/kn + |ft|²/kt)."""
    e = 0.0
    for i in O.interactions:
        if not i.isReal:
            continue
        ph = i.phys
        if ph.kn > 0:
            e += 0.5 * ph.normalForce.squaredNorm() / ph.kn
        if ph.ks > 0:
            e += 0.5 * ph.shearForce.squaredNorm() / ph.ks
    return e


class Driver:
    """Steps a periodic YADE cell under mixed strain/stress control and keeps the accounts.

    Parameters
    ----------
    p0 : consolidation pressure (Pa), the scale of divergence checks.
    control : normalised control spec (micro_yade.cell.spec).
    """

    def __init__(self, p0: float, control: dict) -> None:
        self.p0 = p0
        self.control = control
        self.cell = O.cell
        self.dt = O.dt
        self.servo_steps = control["servo_steps"]
        self.kin_ratio = control["kinetic_ratio_max"]
        self.blowup = control["stress_blowup"] * p0
        self.C = tangent_mandel()
        self.C_floor = 1e-3 * float(np.trace(self.C[:3, :3])) / 3.0 + 1e-30
        self._servo_cache = {}
        self.D = mandel(self.cell.velGrad)     # the command pending from the saved state
        self.reset_accounts()

    # ------------------------------------------------------------------ accounts
    def reset_accounts(self) -> None:
        """Take the current state as the origin of strain and of the energy accounts."""
        self.F_inv = self.cell.trsf.inverse()
        self.V0 = self.cell.volume
        self.V = self.V0
        self.eps = [0.0] * 6
        S = utils.getStress()
        self.S = S
        self.sig = mandel(S)
        self.steps = 0
        self.time = 0.0
        self.W = 0.0            # external work, J
        self.W_abs = 0.0        # sum of |dW|, J (scale of the balance)
        self.w = 0.0            # external work density, sum sig:deps
        self.Ef = energy_value("plastDissip")
        self.Ed = energy_value("nonviscDamp")
        self.Ef0, self.Ed0 = self.Ef, self.Ed
        self.df = 0.0           # frictional dissipation density (eq. 24)
        self.dd = 0.0           # damping dissipation density
        self.Eel0 = energy_value("elastPotential")
        self.K0 = energy_value("kinetic")
        self.max_rate = 0.0

    def balance(self) -> tuple[float, float, float, float, float, float, float]:
        """Energy balance in J: (W, stored, frictional, damping, kinetic, residual, scale).

        residual = W - dE_el - D_fric - D_damp - dE_kin; scale = max(sum |dW|, E_el).
        """
        eel = energy_value("elastPotential")
        kin = energy_value("kinetic")
        d_el, d_k = eel - self.Eel0, kin - self.K0
        d_f, d_d = self.Ef - self.Ef0, self.Ed - self.Ed0
        res = self.W - d_el - d_f - d_d - d_k
        scale = max(self.W_abs, abs(eel), abs(self.Eel0), 1e-300)
        return self.W, d_el, d_f, d_d, d_k, res, scale

    # ------------------------------------------------------------------ control
    def refresh_tangent(self) -> None:
        self.C = tangent_mandel()
        self._servo_cache = {}

    def _servo(self, mask):
        key = tuple(mask)
        if key not in self._servo_cache:
            s = [i for i in range(6) if mask[i]]
            e = [i for i in range(6) if not mask[i]]
            C = self.C + self.C_floor * np.eye(6)
            css_inv = np.linalg.inv(C[np.ix_(s, s)]).tolist() if s else []
            cse = C[np.ix_(s, e)].tolist() if s and e else [[] for _ in s]
            self._servo_cache[key] = (s, e, css_inv, cse, C.tolist())
        return self._servo_cache[key]

    def rates(self, mask: list[bool], strain_rates: list[float], targets: list[float],
              rate_cap: float) -> list[float]:
        """Rate of deformation D (Mandel) for the next step.

        Strain-controlled components take ``strain_rates[i]``; stress-controlled ones are set
        so that the stress approaches ``targets[i]`` with a relaxation time of
        ``servo_steps`` steps, accounting for the pending command and the coupling through
        the tangent: D_s = C_ss^-1 [(tau_s - sig_s - dt C D_prev)_s / (n dt) - C_se D_e],
        clipped to ``rate_cap``.
        """
        s, e, css_inv, cse, C = self._servo(mask)
        D = [0.0] * 6
        for i in e:
            D[i] = strain_rates[i]
        if s:
            dt, n, Dp, sig = self.dt, self.servo_steps, self.D, self.sig
            rhs = []
            for a, i in enumerate(s):
                Ci = C[i]
                pred = sig[i] + dt * (Ci[0] * Dp[0] + Ci[1] * Dp[1] + Ci[2] * Dp[2]
                                      + Ci[3] * Dp[3] + Ci[4] * Dp[4] + Ci[5] * Dp[5])
                r = (targets[i] - pred) / (n * dt)
                row = cse[a]
                for b, j in enumerate(e):
                    r -= row[b] * D[j]
                rhs.append(r)
            for a, i in enumerate(s):
                row = css_inv[a]
                v = 0.0
                for b in range(len(s)):
                    v += row[b] * rhs[b]
                if v > rate_cap:
                    v = rate_cap
                elif v < -rate_cap:
                    v = -rate_cap
                D[i] = v
        return D

    # ------------------------------------------------------------------ stepping
    def step(self, D: list[float]) -> None:
        """Impose D (Mandel rate of deformation) and advance one DEM step."""
        self.cell.velGrad = matrix(D)
        self.D = D
        O.step()
        F = self.cell.trsf
        dF = F * self.F_inv - Matrix3.Identity
        self.F_inv = F.inverse()
        de = mandel(dF)
        S = utils.getStress()
        sig = mandel(S)
        V = self.cell.volume
        old = self.sig
        dw = 0.5 * ((old[0] + sig[0]) * de[0] + (old[1] + sig[1]) * de[1]
                    + (old[2] + sig[2]) * de[2] + (old[3] + sig[3]) * de[3]
                    + (old[4] + sig[4]) * de[4] + (old[5] + sig[5]) * de[5])
        Vm = 0.5 * (V + self.V)
        self.W += Vm * dw
        self.W_abs += abs(Vm * dw)
        self.w += dw
        eps = self.eps
        for i in range(6):
            eps[i] += de[i]
        Ef, Ed = energy_value("plastDissip"), energy_value("nonviscDamp")
        self.df += (Ef - self.Ef) / V
        self.dd += (Ed - self.Ed) / V
        self.Ef, self.Ed = Ef, Ed
        self.S, self.sig, self.V = S, sig, V
        self.steps += 1
        self.time += self.dt
        self._check(sig, V)

    def _check(self, sig, V):
        tr = sig[0] + sig[1] + sig[2]
        if not math.isfinite(tr) or not all(math.isfinite(x) for x in sig):
            raise Diverged(f"stress became NaN/inf at step {self.steps}")
        big = max(abs(x) for x in sig)
        if big > self.blowup:
            raise Diverged(f"stress exploded at step {self.steps}: |sig| = {big:.3g} Pa "
                           f"> {self.blowup:.3g} Pa")
        if not 0.2 < V / self.V0 < 5.0:
            raise Diverged(f"cell volume changed by a factor {V / self.V0:.3g} at step "
                           f"{self.steps}")
        kin = energy_value("kinetic")
        eel = max(energy_value("elastPotential"), self.Eel0)
        if not math.isfinite(kin) or kin > self.kin_ratio * eel:
            raise Diverged(f"kinetic energy exploded at step {self.steps}: {kin:.3g} J > "
                           f"{self.kin_ratio:g} x elastic energy {eel:.3g} J")

    # ------------------------------------------------------------------ helpers
    def pressure(self) -> float:
        return -(self.sig[0] + self.sig[1] + self.sig[2]) / 3.0
