"""Step-end tangents of `TangentController` across a free flight (default run).

Without friction (mu = 0) a 2D granule's vertical motion does not depend on
the side clearance d0: floor and ceiling see the same trajectory whatever the
walls do. So the derivative of the vertical state in d0 is exactly zero,
while the horizontal one is large (~1e5 m/s per m here). The numerical
derivative keeps that only if the step that enters a floor contact moves with
that onset, not with the last wall event: before the steps of a free flight
carried the tangent of the onset ahead (`onset_ahead`), the floor impact at
23.7 ms gave d v_y / d d0 = 2.2e-3 (peak 0.46) m/s per m, and d r_pid / d d0
was 3.9e-4 off central differences.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_gradients import R_G, scene1_2d  # the single 2D granule

import pidjax


@pytest.mark.slow
def test_vertical_motion_has_no_tangent_in_the_side_clearance():
    def run(d0):
        sol = pidjax.simulate(
            scene1_2d(d0, 3e-3, 0.0), F0=5e3, t_end=0.05, tol=1e-11, n_samples=2001,
            adjoint="forward", throw=False,
        )  # fmt: skip
        return sol.velocities[:, 0, :], sol.stats.impacts, sol.positions[:, 0, 1]

    (vel, impacts, y), (dvel, _, dy) = jax.jvp(
        run, (jnp.asarray(2e-3),), (jnp.asarray(1.0),)
    )
    y = np.asarray(y)
    # The floor and the ceiling are both hit (gaps below zero), and the walls.
    assert y.min() < R_G and y.max() > R_G + 3e-3 + 1e-3 - 1e-9
    assert int(impacts) >= 4
    horizontal = float(np.abs(np.asarray(dvel[:, 0])).max())
    assert horizontal > 1e3
    # Measured 1.6e-11 m/s per m (1.6e-16 of the horizontal), against 0.46
    # before `onset_ahead`.
    assert float(np.abs(np.asarray(dvel[:, 1])).max()) <= 1e-9 * horizontal
    assert float(np.abs(np.asarray(dy)).max()) <= 1e-12
