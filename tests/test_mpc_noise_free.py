"""Without noise the CEC never touches an obstacle when a safe path exists (issue 8.5).

The scenarios put obstacles on the reference and let the reference outrun the robot, the
cases where the QP's soft rows used to trade the first step's clearance for later steps.
"""

import numpy as np
import pytest

import mpc
import sim


def _scenario(seed: int) -> sim.Scenario:
    rng = np.random.default_rng(seed)
    period = int(rng.integers(40, 70))  # the Lissajous then outruns v_max = 1
    ref = sim.Lissajous(period=period)
    pts = ref(np.arange(period))[:, :2]
    obstacles = []
    for _ in range(3):
        c = pts[rng.integers(5, period)] + rng.normal(0, 0.1, 2)
        obstacles.append([c[0], c[1], float(rng.uniform(0.15, 0.4))])
    x0 = ref(0)
    keep = [o for o in obstacles if np.hypot(o[0] - x0[0], o[1] - x0[1]) > o[2] + 0.3]
    return sim.Scenario(reference=ref, obstacles=keep, x0=x0, steps=110, noise_std=(0, 0, 0))


@pytest.mark.parametrize("seed", range(8))
def test_noise_free_runs_keep_the_clearance_floor(seed):
    scenario = _scenario(seed)
    cec = mpc.CEC(scenario)
    result = sim.simulate(cec, scenario, noise=False)
    assert result.collisions == 0
    assert result.min_clearance >= cec.settings.margin - 1e-9
