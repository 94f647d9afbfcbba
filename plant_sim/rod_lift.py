"""The truth rod lifted over one control period.

The FE rod (Eqs. 17–19) is discretized exactly once at the substep h = Δt/m with the
first-order hold (`rtctl.model.rod.discretize(..., "foh")`): over substep j the tip force
ramps linearly from its start value s_j to its end value e_j,

    x_{j+1} = Φ_h x_j + Γ0 s_j + Γ1 e_j.

Start and end values are separate inputs, so a jump at a substep node (zero-order hold,
a delayed step) is exact too. Unrolled over the period, the end state and the outputs at the
substep nodes are linear in (x_0, s_0, e_0, …, s_{m−1}, e_{m−1}):

    [x_m; y_0..y_{m−1}; v_0..v_{m−1}] = W [x_0; s_0; e_0; …],

y = tip position, v = tip velocity (at t_k + j h). W is precomputed, so a period costs one
matrix–vector product. Exact discretization only: the FE system is stiff (|λ| ~ 1e8 s⁻¹ at
N = 16).
"""

from __future__ import annotations

import numpy as np

from rtctl.model.rod import RodModel, discretize


class LiftedRod:
    """Frozen structure: W and the slices of its output (no state)."""

    def __init__(self, model: RodModel, period_s: float, substeps: int) -> None:
        m, n, N = int(substeps), model.n_states, model.elements
        disc = discretize(model, period_s / m, "foh")
        cols = n + 2 * m
        X = np.zeros((n, cols))
        X[:, :n] = np.eye(n)
        Cy = model.C
        Cv = np.zeros(n)
        Cv[N + N - 1] = 1.0
        rows_y, rows_v = [], []
        for j in range(m):
            rows_y.append(Cy @ X)
            rows_v.append(Cv @ X)
            X = disc.Phi @ X
            X[:, n + 2 * j] += disc.Gamma0
            X[:, n + 2 * j + 1] += disc.Gamma1
        self.W = np.ascontiguousarray(np.vstack([X, np.array(rows_y), np.array(rows_v)]))
        self.n_states = n
        self.substeps = m
        self.model = model
        self.substep_model = disc

    def propagate(self, x0: np.ndarray, force_se_N: np.ndarray) -> tuple[np.ndarray, ...]:
        """(x_m, tip y_0..y_{m−1} in m, tip velocity v_0..v_{m−1} in m/s).

        force_se_N: (2m,) interleaved substep start/end tip forces s_0, e_0, s_1, e_1, … (N).
        """
        n, m = self.n_states, self.substeps
        out = self.W @ np.concatenate((x0, force_se_N))
        return out[:n], out[n:n + m], out[n + m:]
