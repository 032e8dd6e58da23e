"""Test oracle for :func:`hairfit.superhelix.solve_statics`: scipy's L-BFGS-B on the numpy energy.

An independent minimizer (scipy's) of the reference energy (:func:`hairfit.superhelix.energy_and_gradient`),
over all strands' parameters stacked (the total energy is the sum of independent strand energies), in the same
scaled variables ``z = (q − q⁰) √(2 k ℓ w)`` and from the same straight start as the compiled solver.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from hairfit.superhelix import SuperHelixConfig, energy_and_gradient


def scipy_statics(
    *, lengths: np.ndarray, frame0: np.ndarray, natural, stiffness: float, boundary, config: SuperHelixConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(energy (S,), history (iterations + 1, S))`` of the minimum scipy finds."""
    cfg = config or SuperHelixConfig()
    lengths = np.asarray(lengths, dtype=np.float64)
    s, n = lengths.shape[0], cfg.n_elements
    nat = np.broadcast_to(np.asarray(natural, dtype=np.float64), (s, 3))
    w = np.array([1.0, 1.0, max(cfg.twist_weight, 1e-3)])
    scale = np.sqrt(2.0 * stiffness * lengths / n)[:, None, None] * np.sqrt(w)
    q0 = nat[:, None, :]
    kw = {"lengths": lengths, "frame0": frame0, "natural": natural, "stiffness": stiffness, "boundary": boundary,
          "config": cfg}  # fmt: skip

    def fg(zf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e, g, _ = energy_and_gradient(zf.reshape(s, n, 3) / scale + q0, **kw)
        return e, (g / scale).ravel()

    start = np.zeros((s, n, 3))
    start[..., 2] = nat[:, None, 2]
    z0 = ((start - q0) * scale).ravel()
    def total(zf: np.ndarray) -> tuple[float, np.ndarray]:
        e, g = fg(zf)
        return float(e.sum()), g

    hist = [fg(z0)[0]]
    res = minimize(total, z0, jac=True, method="L-BFGS-B", callback=lambda zf: hist.append(fg(zf)[0]),
                   options={"maxiter": cfg.max_iter, "gtol": cfg.gtol, "ftol": 1e-15, "maxcor": cfg.history})  # fmt: skip
    return fg(res.x)[0], np.asarray(hist)
