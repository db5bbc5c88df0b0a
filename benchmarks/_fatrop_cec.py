"""The CEC's problem with exact nonlinear obstacle constraints, solved by CasADi's fatrop.

:class:`FatropCEC` is :class:`mpc.NLP` posed with a CEC's settings (``mpc.NLP(scenario,
settings=cec.settings)``: the CEC's horizon, weights, discount, terminal weight, noise
back-off and quadratic heading term, hard constraints ‖p_t − c‖² >= (r + m_t)²) with the
IPOPT solver replaced by fatrop (shipped in casadi >= 3.6), a structure-exploiting
interior-point method for optimal control problems. Everything else — the bounds, the
relaxation when noise pushed the robot into a margin, the warm start from the shifted
previous plan, the fallbacks — is :class:`mpc.NLP`'s, unchanged: the solver object
translates between the NLP's layout and the stage-wise one fatrop's structure detection
needs.

The NLP's decision vector is [u_0, x_1, u_1, x_2, ..., u_{T-1}, x_T] with the dynamics
rows first and then the obstacle rows. Fatrop's ``structure_detection="auto"`` needs the
states and controls in stage order, x_0 among the variables, and each stage's
constraints in order, so the problem is rebuilt (same expressions) as
``w = [x_0, u_0, x_1, u_1, ..., x_T]`` (x_0 fixed to the measured state by its bounds)
with, per stage t = 0 ... T-1: the gap-closing rows x_{t+1} − f(x_t, u_t) = 0, then the
obstacle rows of x_t (t >= 1); and the obstacle rows of x_T last. (The detection refuses
the path rows before the gap-closing ones, or x_{t+1}'s after stage t's.)
"""

from __future__ import annotations

import numpy as np

from mpc.cec import CEC
from mpc.nlp import NLP
from mpc.settings import CECSettings
from sim.scenario import Scenario

__all__ = ["FatropCEC", "fatrop_available"]


def fatrop_available() -> str | None:
    """None if casadi with fatrop is installed, else the reason it is not."""
    try:
        import casadi
    except ImportError:
        return "casadi is not installed (pip install safe-tracking[nlp])"
    if not casadi.has_nlpsol("fatrop"):
        return f"casadi {casadi.__version__} has no fatrop plugin"
    return None


class _StageWise:
    """A callable with the interface of ``casadi.nlpsol`` in the NLP's layout, solving the
    stage-wise problem with fatrop."""

    def __init__(self, nlp: FatropCEC, options: dict) -> None:
        import casadi as ca

        T, dt = nlp.horizon, nlp.scenario.dt
        obstacles = nlp.scenario.obstacles
        n_obs = len(obstacles)
        x0p = ca.SX.sym("x0", 3)
        ref = ca.SX.sym("ref", 3, T)
        X = [ca.SX.sym(f"x{t}", 3) for t in range(T + 1)]
        U = [ca.SX.sym(f"u{t}", 2) for t in range(T)]
        Q, R = ca.DM(nlp.Q), ca.DM(nlp.R)

        def state_cost(x, r):
            dp = x[:2] - r[:2]
            if nlp.heading_cost == "seed":
                heading = (1 - ca.cos(x[2] - r[2])) ** 2
            else:
                heading = (x[2] - r[2]) ** 2
            return ca.mtimes([dp.T, Q, dp]) + nlp.q * heading

        def clearances(x):
            return [(x[0] - c[0]) ** 2 + (x[1] - c[1]) ** 2 for c in obstacles]

        cost = 0
        rows, equality = [], []
        # stage-wise rows, and where each of the NLP's g rows goes among them
        dyn_rows, obs_rows = np.zeros((T, 3), dtype=int), np.zeros((T, n_obs), dtype=int)
        variables = []
        for t in range(T):
            variables += [X[t], U[t]]
            u = U[t]
            nxt = X[t] + dt * ca.vertcat(ca.cos(X[t][2]) * u[0], ca.sin(X[t][2]) * u[0], u[1])
            dyn_rows[t] = np.arange(3) + sum(r.shape[0] for r in rows)
            rows.append(X[t + 1] - nxt)
            equality += [True] * 3
            if t > 0:  # the path constraints of stage t come after its gap-closing rows
                obs_rows[t - 1] = np.arange(n_obs) + sum(r.shape[0] for r in rows)
                rows += clearances(X[t])
                equality += [False] * n_obs
            weight = nlp.terminal if t == T - 1 else 1.0
            state = weight * state_cost(X[t + 1], ref[:, t])
            cost += nlp.gamma**t * (state + ca.mtimes([u.T, R, u]))
        variables.append(X[T])
        obs_rows[T - 1] = np.arange(n_obs) + sum(r.shape[0] for r in rows)
        rows += clearances(X[T])
        equality += [False] * n_obs
        problem = {
            "x": ca.vertcat(*variables),
            "p": ca.vertcat(x0p, ca.vec(ref)),
            "f": cost,
            "g": ca.vertcat(*rows),
        }
        opts = {
            "structure_detection": "auto",
            "equality": equality,
            "expand": True,
            "print_time": False,
            "error_on_fail": False,
            "fatrop": {"print_level": 0, **options},
        }
        self._solver = ca.nlpsol("fatrop_cec", "fatrop", problem, opts)
        self._n_g = len(equality)
        # the NLP's g rows (dynamics t-major, then obstacles t-major) in the stage-wise g
        self._g_index = np.concatenate([dyn_rows.ravel(), obs_rows.ravel()])
        self._x0_rows = np.arange(3)
        self._T = T

    def __call__(self, x0, p, lbx, ubx, lbg, ubg):
        lbg2, ubg2 = np.zeros(self._n_g), np.zeros(self._n_g)
        lbg2[self._g_index], ubg2[self._g_index] = lbg, ubg
        x_measured = np.asarray(p, dtype=float)[:3]
        w0 = np.concatenate([x_measured, x0])
        lbx2 = np.concatenate([x_measured, lbx])  # x_0 fixed by its bounds
        ubx2 = np.concatenate([x_measured, ubx])
        sol = self._solver(x0=w0, p=p, lbx=lbx2, ubx=ubx2, lbg=lbg2, ubg=ubg2)
        return {"x": np.asarray(sol["x"]).ravel()[3:], "f": sol["f"]}

    def stats(self) -> dict:
        st = self._solver.stats()
        status = "Solve_Succeeded" if st.get("success") else str(st.get("return_status"))
        return {"return_status": status, "iter_count": int(st.get("iter_count", 0))}


class FatropCEC(NLP):
    """:class:`mpc.NLP` with a CEC's settings, solved by fatrop instead of IPOPT.

    Parameters
    ----------
    scenario : Scenario
    settings : mpc.CECSettings, optional
        The CEC whose problem is posed; ``mpc.CEC(scenario).settings`` by default.
    **overrides
        Fields of :class:`mpc.NLPSettings` (e.g. ``horizon=15``, ``max_iter=50``);
        ``max_iter`` and ``tol`` are passed to fatrop.

    Raises
    ------
    ImportError
        If casadi or its fatrop plugin is missing.
    """

    def __init__(
        self, scenario: Scenario, settings: CECSettings | None = None, **overrides
    ) -> None:
        reason = fatrop_available()
        if reason is not None:
            raise ImportError(f"FatropCEC needs fatrop: {reason}")
        if settings is None:
            settings = CEC(scenario).settings
        super().__init__(scenario, settings=settings, **overrides)

    def _build(self) -> None:
        super()._build()  # the bounds and row layout of mpc.NLP (and its IPOPT solver)
        self._solver = _StageWise(self, {"max_iter": self.max_iter, "tol": self.tol})

    def __repr__(self) -> str:
        return "Fatrop" + super().__repr__()
