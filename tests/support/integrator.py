"""The integrator flight of the differenced-noise tests: x' = b u, y = x, measured as revolution
means (p(i+1) − p(i)) / dt of positions p with white end-point error, generated directly (exact
double integrals of a piecewise-constant input), independently of the output-error engine."""

from __future__ import annotations

import numpy as np

#: x' = b u, y = x
INTEGRATOR = {"model": {"time": "t", "states": ["x"], "inputs": ["u"]},
              "equations": {"x": {"bias": False, "terms": {"b": "u"}}}}


def integrator_flight(seed: int, n: int, dt: float, x0: float, b: float, sigma_p: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.random.Generator]:
    """Input u (n,), crossing times t (n+1,), the first and second integrals I1, I2 of u at the
    crossings, positions p (n+1,) = x0 t + b I2 + white error of ``sigma_p``, and the generator
    (for further draws after these)."""
    rng = np.random.default_rng(seed)
    u = rng.choice([-1.0, 1.0], size=n)
    t = dt * np.arange(n + 1)
    I1, I2 = np.zeros(n + 1), np.zeros(n + 1)
    for j in range(n):        # exact: u constant over each interval
        I1[j + 1] = I1[j] + u[j] * dt
        I2[j + 1] = I2[j] + I1[j] * dt + u[j] * dt ** 2 / 2
    p = x0 * t + b * I2 + sigma_p * rng.normal(size=n + 1)
    return u, t, I1, I2, p, rng
