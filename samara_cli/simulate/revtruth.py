"""Per-revolution truth of a simulated flight (definition: ``truth.REVOLUTION_DEFINITION``).

Everything between frames is evaluated by cubic Hermite interpolation of the exact augmented
states with their exact derivatives ż = A z + B u (the input is constant over each frame
interval, so each interval is smooth): error O(h⁴ z''''), about 1e-12 of the signal at 500 Hz.
Vectorised over revolutions (in chunks of revolutions to bound memory).
"""

from __future__ import annotations

import math

import numpy as np

from samara_cli.simulate.geometry import hermite

TWO_PI = 2.0 * math.pi


class _Interp:
    """Evaluate the quantities the revolution truth needs at arbitrary times.

    Node columns (value at each frame, right-limit derivative): 0 du, 1 dβ0, 2 dβ1c, 3 f (turn lag
    state; the held input itself when there is no lag), 4 ψ_cg, 5 ψ_w, 6 x, 7 y, 8 z (CG), 9 ∫dθ0 dt.
    The left-limit derivative at frame k+1 differs from the right one by ``jump`` times the input
    change a[k+1] − a[k].
    """

    def __init__(self, mod, t, z, a, x, y, vx, vy):
        self.mod, self.t, self.a, self.z = mod, t, a, z
        self.h = t[1] - t[0]
        self.n = t.shape[0]
        zd = {i: mod.zdot_col(z, a, i) for i in (0, 3, 4, 5, 9)}
        lag = mod.lag
        cum_a = np.concatenate([[0.0], np.cumsum(a[:-1]) * self.h])
        # node columns as rows (10, n): contiguous copies, gathered per row
        self.V = np.array([z[:, 0], z[:, 3], z[:, 4], z[:, 5] if lag else a, mod.psi_cg(z, t), mod.psi_w(z, t),
                           x, y, mod.height(z, t), cum_a])
        self.D = np.array([zd[0], zd[3], zd[4], zd[5] if lag else np.zeros_like(a),
                           mod.psi_dot(z, a), mod.ss * mod.omega(z), vx, vy, mod.spec.climb_m_s - zd[9], a])
        Bc = mod.Bc
        jump = np.zeros(10)
        jump[[0, 1, 2]] = Bc[[0, 3, 4]]
        if lag:
            jump[3] = Bc[5]
        else:
            jump[4] = mod.st * mod.kappa0 * mod.u0 * mod.k
        jump[9] = 1.0
        self.jump = jump

    def _index(self, tq):
        k = np.clip(np.floor(tq / self.h).astype(np.int64), 0, self.n - 2)
        return k, tq - self.t[k]

    def at(self, tq):
        """Node columns at times ``tq``: array (10, *tq.shape), and the held input there."""
        k, tau = self._index(tq)
        ak = self.a[k]
        da = ak - self.a[k + 1]
        v = np.empty((10,) + np.shape(tq))
        for c in range(10):   # 10 columns, each vectorised over all query times
            d1 = self.D[c, k + 1] + da * self.jump[c] if self.jump[c] else self.D[c, k + 1]
            v[c] = hermite(self.V[c, k], self.V[c, k + 1], self.D[c, k], d1, tau, self.h)
        if not self.mod.lag:
            v[3] = ak
        return v, ak

    def states(self, tq):
        """Full augmented states at a few times ``tq`` (shape (k,)) and the held input."""
        k, tau = self._index(tq)
        z0, z1, ak = self.z[k], self.z[k + 1], self.a[k]
        d0 = self.mod.zdot(z0, ak)
        d1 = self.mod.zdot(z1, ak)
        return hermite(z0, z1, d0, d1, tau[..., None], self.h), ak

    def harmonics(self, v):
        """Truth flap harmonics β0, β1s, β1c (rad) from node columns."""
        mod = self.mod
        u = mod.u0 + v[0]
        pd = mod.st * mod.kappa0 * (u + mod.u0 * mod.k * v[3])
        return mod.spec.beta0_rad + v[1], np.arctan(-u * pd / 9.80665), mod.spec.beta1c_rad + v[2]

    def beta(self, v, ak):
        """Truth flap angle from node columns: β = β0 + β1s sin ψ + β1c cos ψ exactly."""
        b0, b1s, b1c = self.harmonics(v)
        psi = v[5] - v[4]
        return b0 + b1s * np.sin(psi) + b1c * np.cos(psi)


def _crossings(it: _Interp) -> np.ndarray:
    """Exact times where s_spin·ψ_w crosses a multiple of 2π (increasing)."""
    ss = it.mod.ss
    phi = ss * it.V[5]
    lev = np.floor(phi / TWO_PI)
    k = np.nonzero(lev[1:] > lev[:-1])[0]
    target = (lev[k] + 1) * TWO_PI
    # Newton on the Hermite cubic of phi over [t_k, t_k+1] (phi' = Ω, continuous)
    p0, p1 = phi[k], phi[k + 1]
    om0, om1 = ss * it.D[5, k], ss * it.D[5, k + 1]
    h = it.h
    tau = (target - p0) / (p1 - p0) * h
    for _ in range(6):
        s = tau / h
        val = hermite(p0, p1, om0, om1, tau, h) - target
        der = ((6 * s * s - 6 * s) * p0 + (3 * s * s - 4 * s + 1) * h * om0
               + (-6 * s * s + 6 * s) * p1 + (3 * s * s - 2 * s) * h * om1) / h
        tau = np.clip(tau - val / der, 0.0, h)
    return it.t[k] + tau


def revolution_truth(mod, t, z, a, x, y, vx, vy, samples: int = 64, chunk: int = 4096) -> dict:
    """Per-revolution truth arrays (see ``truth.REVOLUTION_DEFINITION``).

    Parameters
    ----------
    mod : truth._Model
    t : ndarray (n,) frame times, s;  z : ndarray (n, 10) augmented states;  a : ndarray (n,) applied dθ0, rad
    x, y, vx, vy : ndarray (n,) CG horizontal position (m) and velocity (m/s) at frames
    samples : int
        Uniform samples per revolution for the harmonic fit and the time averages.
    chunk : int
        Revolutions evaluated at once.

    Returns
    -------
    dict of str -> ndarray, one entry per revolution.
    """
    it = _Interp(mod, t, z, a, x, y, vx, vy)
    tc = _crossings(it)
    nrev = max(0, tc.size - 1)
    t0, t1 = tc[:-1], tc[1:]
    period = t1 - t0
    tm = 0.5 * (t0 + t1)
    va, _ = it.at(t0)
    vb, _ = it.at(t1)
    vbx, vby, vbz = (vb[6:9] - va[6:9]) / period
    u = np.hypot(vbx, vby)
    psi_dot = (vb[4] - va[4]) / period
    theta_mean = (vb[9] - va[9]) / period

    zm, am = it.states(tm)
    vm, _ = it.at(tm)
    model_psi = vm[4]
    psi_cg = np.unwrap(np.arctan2(vby, vbx)) if nrev else np.zeros(0)
    if nrev:
        psi_cg += TWO_PI * np.round((model_psi[0] - psi_cg[0]) / TWO_PI)

    # harmonic fit and time averages on dense uniform samples, in chunks of revolutions
    coef = np.empty((nrev, 3))
    harm = np.empty((nrev, 3))
    mean_xyz = np.empty((nrev, 3))
    frac = (np.arange(samples) + 0.5) / samples
    for c0 in range(0, nrev, chunk):
        sl = slice(c0, min(nrev, c0 + chunk))
        tq = t0[sl, None] + period[sl, None] * frac[None]
        vq, aq = it.at(tq)
        beta = it.beta(vq, aq)
        psi = vq[5] - vq[4]
        X = np.stack([np.ones_like(psi), np.sin(psi), np.cos(psi)], axis=-1)
        XtX = np.einsum("rki,rkj->rij", X, X)
        Xty = np.einsum("rki,rk->ri", X, beta)
        coef[sl] = np.linalg.solve(XtX, Xty[..., None])[..., 0]
        harm[sl] = np.stack([h.mean(axis=1) for h in it.harmonics(vq)], -1)
        mean_xyz[sl] = vq[6:9].mean(axis=2).T
    spec = mod.spec
    b1s, b1c = harm[:, 1], harm[:, 2]
    cw = -psi_dot
    model_u = mod.u(zm)
    model_pd = mod.psi_dot(zm, am)
    return {
        "rev": np.arange(nrev, dtype=np.int64), "t": tm, "t_start": t0, "t_end": t1, "period": period,
        "omega": TWO_PI / period, "beta0": harm[:, 0], "beta1s": b1s, "beta1c": b1c,
        "eq11_beta0": coef[:, 0], "eq11_beta1s": coef[:, 1], "eq11_beta1c": coef[:, 2],
        "vx": vbx, "vy": vby, "vz": vbz, "psi_cg": psi_cg, "x": vm[6], "y": vm[7], "z": vm[8],
        "theta0": spec.theta0_rad + theta_mean,
        "u": u, "w": -vbz, "V": np.sqrt(u * u + vbz * vbz), "gamma": np.arctan2(vbz, u),
        "r_turn": model_u / np.abs(model_pd), "psi_cg_dot": psi_dot, "psi_cg_dot_cw": cw,
        "p": -cw * np.sin(b1c), "q": cw * np.cos(b1c) * np.sin(b1s), "r": cw * np.cos(b1c) * np.cos(b1s),
        "x_mean": mean_xyz[:, 0], "y_mean": mean_xyz[:, 1], "z_mean": mean_xyz[:, 2],
        "model_u": model_u, "model_w": mod.w0 + zm[:, 1], "model_omega": mod.omega(zm),
        "model_beta0": mod.beta0(zm), "model_beta1s": mod.beta1s(zm, am), "model_beta1c": mod.beta1c(zm),
        "model_psi_cg": model_psi, "model_psi_cg_dot": model_pd, "model_r_turn": model_u / np.abs(model_pd),
        "model_theta0": spec.theta0_rad + am,
        "d_u": zm[:, 0], "d_w": zm[:, 1], "d_omega": zm[:, 2], "d_beta0": zm[:, 3], "d_beta1c": zm[:, 4],
        "d_theta0": theta_mean,
    }
