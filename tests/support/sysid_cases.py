"""The sysid tests' reference cases: the note's Table 2 parameters and point-sampled flights
of the default model simulated independently of the engine (``scipy.signal`` ZOH)."""

from __future__ import annotations

import numpy as np

from samara_cli.sysid import default_model
from samara_cli.sysid.statespace import structure
from samara_cli.table import Table

#: Table 2 output-error column with X_u made stable (the Monte Carlo truth of bench_sysid.py)
STABLE = {"X_u": -0.8978, "X_w": 1.6108, "X_theta0": 114.35, "Z_Omega": 0.2237, "Z_beta0": -17.695,
          "Z_theta0": 38.942, "Omega_Omega": -2.2649, "Omega_beta0": 1231.1, "beta0_Omega": -0.0063,
          "beta0_theta0": -2.3455, "beta1c_u": 0.5628, "beta1c_Omega": 0.0872, "beta1c_beta0": -22.543}
#: Table 2 output-error column as printed (X_u > 0: unstable forward-speed mode)
TABLE2_OE = dict(STABLE, X_u=0.8978)
#: sample interval, s
DT = 0.1
STATES = ("u", "w", "omega", "beta0", "beta1c")


def sim_record(A: np.ndarray, B: np.ndarray, n: int, rng: np.random.Generator, noise_rel: float, rho: float = 0.0,
               bias: np.ndarray | None = None, x0: np.ndarray | None = None, dt: float = DT,
               amp: float = 0.004) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One record: multistep θ0 (amplitude ``amp`` rad, holds of 3-8 samples), ZOH simulation by
    ``scipy.signal.dlsim``, outputs y = x + v with v white (or AR(1) with coefficient ``rho``)
    scaled to ``noise_rel`` of each state's standard deviation. Returns (u (n, 1), y, x)."""
    from scipy.signal import cont2discrete, dlsim, lfilter

    u = np.repeat(rng.choice([-1.0, 1.0], size=n) * amp, rng.integers(3, 9, size=n))[:n]
    b = np.zeros(5) if bias is None else np.asarray(bias, float)
    Ad, Bd, Cd, Dd, _ = cont2discrete((A, np.column_stack([B, b]), np.eye(5), np.zeros((5, 2))), dt)
    x0 = rng.normal(size=5) * np.array([0.02, 0.02, 0.3, 0.002, 0.002]) if x0 is None else x0
    _, y, x = dlsim((Ad, Bd, Cd, Dd, dt), np.column_stack([u, np.ones(n)]), x0=x0)
    e = rng.normal(size=y.shape)
    if rho:
        e = lfilter([np.sqrt(1 - rho**2)], [1.0, -rho], e, axis=0)
    return u[:, None], y + noise_rel * e * y.std(axis=0), x


def trim_tables(n_records: int = 2, n: int = 200, seed: int = 0, noise: float = 0.02, jitter: float = 0.0,
                nan_head: int = 0) -> list[Table]:
    """Trim-like tables (``rev, t, segment, d_theta0, d_<state>``) of the default model with
    :data:`STABLE` parameters, point samples, white noise; ``jitter`` moves the sample times
    (the ZOH truth sampled at non-uniform times), ``nan_head`` blanks the first rows."""
    st = structure(default_model())
    A, B, _, _ = st.matrices(np.array([STABLE[k] for k in st.names]))
    rng = np.random.default_rng(seed)
    tabs = []
    for _ in range(n_records):
        u, y, _ = sim_record(A, B[:, 0], n, rng, noise)
        t = np.arange(n) * DT
        if jitter:   # per-revolution times are not uniform: sample the ZOH truth at jittered times
            t = t + jitter * DT * np.concatenate([[0.0], rng.uniform(-1, 1, n - 2), [0.0]])
        cols = {"rev": np.arange(n), "t": t, "d_theta0": u[:, 0], "segment": np.zeros(n, dtype=np.int64)}
        for i, s in enumerate(STATES):
            cols[f"d_{s}"] = y[:, i].copy()
            cols[f"d_{s}"][:nan_head] = np.nan
        cols["d_theta0"] = cols["d_theta0"].copy()
        cols["d_theta0"][:nan_head] = np.nan
        tabs.append(Table(cols))
    return tabs


def motor_model_text(column: str) -> str:
    """The shipped Eq. 25 model file with the input θ0 replaced by a motor command whose trim
    table columns are ``d_<column>`` and ``<column>_l1``, ``<column>_l2`` (parameter names kept)."""
    from pathlib import Path

    from samara_cli.sysid.model_file import DEFAULT_MODEL_PATH

    text = Path(DEFAULT_MODEL_PATH).read_text()
    motor = (text.replace('inputs = ["theta0"]', 'inputs = ["motor"]')
             .replace('theta0 = "d_theta0"', f'motor = "d_{column}"')
             .replace('theta0 = ["theta0_l1", "theta0_l2"]', f'motor = ["{column}_l1", "{column}_l2"]')
             .replace('_theta0 = "theta0"', '_theta0 = "motor"'))
    assert '"theta0"' not in motor.split("[equations.u]")[1]
    return motor


def assert_replay_matches_state_fits(tables: list, res) -> int:
    """The replay of ``res`` (model.json, parsed) on ``tables`` gives the state fits R² the stage
    wrote, per method and state, to 1e-9; returns how many were compared."""
    from samara_cli.sysid.analysis import fit_metrics
    from samara_cli.sysid.replay import model_time_histories

    h = model_time_histories(tables, res)
    compared = 0
    for method, key in (("output_error", "x_output_error"), ("equation_error", "x_equation_error")):
        block = res.method(method)
        assert block is not None and block.fits.x is not None
        for j, s in enumerate(h.states):
            z = np.concatenate([r.x[:, j] for r in h.records])
            zh = np.concatenate([getattr(r, key)[:, j] for r in h.records])
            assert abs(fit_metrics(z, zh).r2 - block.fits.x[s].r2) < 1e-9, (method, s)
            compared += 1
    return compared


def stabilising_gain(A: np.ndarray, B: np.ndarray, dt: float) -> np.ndarray:
    """Discrete LQR at the revolution rate (Bryson weights), from scipy's Riccati solver."""
    from scipy.linalg import expm, solve_discrete_are

    n = len(A)
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, B
    E = expm(M * dt)
    Phi, G = E[:n, :n], E[:n, n:]
    Q = np.diag(1.0 / np.array([0.05, 0.1, 3.0, 0.01, 0.03]) ** 2)
    R = np.array([[1.0 / np.radians(0.5) ** 2]])
    P = solve_discrete_are(Phi, G, Q, R)
    return np.linalg.solve(R + G.T @ P @ G, G.T @ P @ Phi)[0]


def quiet_tail_log(seconds: float, seed: int = 7, dt: float = 0.125) -> Table:
    """A long log as the trim stage gives it, from the reference simulator of revolution means:
    Table 2's unstable model under a stabilising loop, a 6 s random multistep from t = 0, then
    quiet trim; revolutions of unequal length (±1 %)."""
    from samara_cli.simulate.averaged import averaged_record, averaged_table
    st = structure(default_model())
    A, B, _, _ = st.matrices(np.array([TABLE2_OE[k] for k in st.names]))
    rng = np.random.default_rng(seed)
    N, n_exc = int(round(seconds / dt)), int(round(6.0 / dt))
    lev = np.zeros(N)
    lev[:n_exc] = np.repeat(rng.choice([-1.0, 1.0], size=n_exc) * 0.0035, rng.integers(2, 6, size=n_exc))[:n_exc]
    u, means = averaged_record(A, B[:, 0], lev, feedback=stabilising_gain(A, B[:, 0], dt), dt=dt)
    tab = averaged_table(u, means, rng, dt)
    # revolutions of unequal length (±1 %, as the spin rate wanders): every interval its own
    # discretisation in the engine (the data are the equal-interval means: a small misfit both
    # paths share)
    edges = np.concatenate([[0.0], np.cumsum(dt * (1 + 0.01 * rng.uniform(-1, 1, N)))])
    cols = dict(tab.columns, t_start=edges[:-1], t_end=edges[1:], t=0.5 * (edges[:-1] + edges[1:]))
    return Table(cols)
