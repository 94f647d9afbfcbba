"""An unknown initial magnetic state (`plant_sim.initial_state = "random"`).

The rod's history before control is not known on a machine: the last job's fields, a
pre-field of unknown size, a power loss at some current. "random" draws such a history,
seeded by plant_sim.seed: from the demagnetized state a first excursion of random sign and
size up to the pre-field, then 1–4 reversals of decreasing size (each 0.2–0.8 of the one
before), then back to H = 0. The remanence it leaves is absorbed in M0 as for every initial
state (the rod starts at rest).
"""

from __future__ import annotations

import numpy as np

#: Stream of plant_sim.seed reserved for the initial state (the node uses spawn 0 and 1).
INITIAL_STATE_STREAM = 0x1A17


def random_history_A_per_m(seed: int, prefield_A_per_m: float) -> np.ndarray:
    """The field turning points of a random history, ending at 0 (A/m)."""
    rng = np.random.default_rng([int(seed), INITIAL_STATE_STREAM])
    peak = prefield_A_per_m * rng.uniform(0.2, 1.0) * rng.choice((-1.0, 1.0))
    points = [peak]
    for _ in range(int(rng.integers(1, 5))):
        points.append(-points[-1] * rng.uniform(0.2, 0.8))
    points.append(0.0)
    return np.array(points)


def random_initial(hem, seed: int, prefield_A_per_m: float):
    """HEM memory after the random history (any HEM with initial/apply)."""
    state = hem.initial("demagnetized", prefield_A_per_m)
    for h in random_history_A_per_m(seed, prefield_A_per_m):
        _, state = hem.apply(state, np.array([h]))
    return state
