"""The CEC's guard: the ordered fallback chain of a step, in one place.

After the step's SQP iterations (:mod:`mpc.sqp`), :meth:`Guard.choose` decides what is
executed, in this order (each a :class:`mpc.Fallback`):

1. the main solver's solution, when there is one;
2. else the rescue solver's solution of the same QP (``"rescue"``);
3. a solution whose first step would enter the first back-off m_1 from outside, or
   come closer than the robot is when it is inside m_1 already, has its speed cut to the
   fastest that keeps m_1 (resp. the robot's clearance) (``"slowed"``); a solution that
   presses (its first or second position enters m_1: the plan pushes in, :meth:`Guard.presses`)
   keeps m_2 instead; one whose first step still comes within ``margin`` of an obstacle
   and closer than the robot is now (the speed limits barring standing still) is
   dropped;
4. without a solution, the previous plan shifted by one step when its next position
   keeps m_1, or does not come closer when the robot is inside it (``"shifted"``);
5. else stop and turn, driving away when the robot is inside m_1 and that gains
   clearance (``"stop"``);
6. inside m_1 (inside m_2 when the solution presses) — or, with moving obstacles, when a
   moving disc can reach the robot within
   the check's H steps — the controls about to be executed are rolled out; if they
   linger where the noise can push the robot into an obstacle (a moving one where it
   will be), the best escape sequence (:mod:`sim.safety.escape`) is executed instead,
   when it does better (``"escape"``);
7. last, a non-finite control (which no path should produce) is replaced by standing
   still (``"stop"``).

:class:`Guard` also holds the safety geometry those tests use: the signed distances of a
point to the walls and obstacles, the exact noise-free next position, a step's collision
bound; the distances of one point are :func:`sim.geometry.point_distances`.

Moving obstacles (:mod:`sim.obstacles`, their motion known exactly): the CEC calls
:meth:`Guard.set_step` with the step k before :meth:`Guard.choose`; the measured position
is then judged against the obstacles where they are at k (:meth:`Guard.here_clearance`),
every next position (the slowed speed, the shifted plan, the stop, a step's collision
bound) against them at k + 1 (:meth:`Guard.clearance`), and the escape rollout's
position t against them at k + t. Standing still is not safe next to a disc that comes
at the robot, so the escape check also runs outside m_1 whenever a moving disc, where it
will be at k + t, is nearer than m_1 plus κ_e σ_p √t plus the farthest the rollout of the
controls about to be executed can be from the robot at step t (:meth:`Guard.moving_near`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import ndtr

from mpc.backends import QPResult
from mpc.plan import Fallback
from sim.geometry import clearance as geometry_clearance
from sim.geometry import point_distances
from sim.model import euler_states, wrap_angle
from sim.safety.escape import (
    MIN_AWAY_SCALE,
    away_heading,
    best_escape,
    escape_margins,
    position_noise,
)
from sim.scenario import Scenario

__all__ = ["Choice", "Escape", "Guard"]

#: Below this distance (m) from the next reference point the stop fallback turns to the
#: reference's heading instead of towards the point.
_NEAR_POINT = 1e-6

#: Two clearances of one point computed by different routes (m) differ by rounding only:
#: standing still does not come closer than the robot is.
_SAME_CLEARANCE = 1e-9


@dataclass(frozen=True, eq=False)
class Escape:
    """An escape taken (step 6): the plan's margin, the escape's, and its first control."""

    own: float
    margin: float
    control: NDArray[np.float64]


@dataclass(eq=False, slots=True)
class Choice:
    """What the guard decided for one step (steps 1-5; 6 and 7 are applied after).

    Attributes
    ----------
    fallback : Fallback or None
        RESCUE, SLOWED, SHIFTED or STOP; None for the main solver's solution.
    result : QPResult or None
        The QP solution executed (None for a plan fallback).
    last : QPResult or None
        The last QP's result as reported (the solution step 3 dropped, when it did); the
        main solver's failure when rescued.
    rescued : bool
        Whether ``result`` is the rescue solver's.
    speed : float or None
        The slowed first speed (step 3).
    controls : ndarray or None
        The fallback's controls (steps 4-5), shape (N, 2).
    solve_time : float
        Seconds spent in the rescue solver.
    first_step_unsafe : bool
        Whether step 3 dropped the solution (its first step came within ``margin``).
    """

    fallback: Fallback | None
    result: QPResult | None
    last: QPResult | None
    rescued: bool = False
    speed: float | None = None
    controls: NDArray[np.float64] | None = None
    solve_time: float = 0.0
    first_step_unsafe: bool = False


class Guard:
    """The ordered fallback chain of :class:`mpc.CEC` and the geometry it decides by.

    Parameters
    ----------
    scenario : Scenario
        Walls, obstacles, limits, time step and noise.
    margin : float
        The clearance floor (``SafetySettings.margin``).
    escape_steps : int or None
        H of the escape check (None: no check).
    escape_backoff : float
        κ_e of the escape check.
    escape_candidates : ndarray or None
        (C, H, 2) sequences the escape check may take (:func:`sim.safety.escape.escape_sequences`).

    Attributes
    ----------
    first_margin : float
        m_1 of the current step, set by the CEC before :meth:`choose`.
    second_margin : float
        m_2 of the current step (inf without a second step), set with ``first_margin``:
        what the executed step keeps instead of m_1 when the plan presses
        (:meth:`presses`).
    pressing : bool
        Whether the solution :meth:`choose` executes this step presses (:meth:`presses`);
        the escape check then also runs inside m_2.
    """

    def __init__(
        self,
        scenario: Scenario,
        margin: float,
        escape_steps: int | None,
        escape_backoff: float,
        escape_candidates: NDArray[np.float64] | None,
    ) -> None:
        sc = scenario
        self.scenario = sc
        self.dt = sc.dt
        self.margin = margin
        self.escape_steps = escape_steps
        self.escape_backoff = escape_backoff
        self.escape_candidates = escape_candidates
        self.first_margin = math.inf
        self.second_margin = math.inf
        self.pressing = False
        self.u_lo = np.array([sc.v_range[0], sc.w_range[0]])
        self.u_hi = np.array([sc.v_range[1], sc.w_range[1]])
        #: the largest |v| the limits allow (m/s): a bound on how far a step can go
        self._fastest = max(abs(float(sc.v_range[0])), abs(float(sc.v_range[1])))
        self._bounds = tuple(float(b) for b in sc.bounds)
        self._discs = np.ascontiguousarray(sc.obstacles.T, dtype=float)
        self._static = sc.obstacles
        self._discs_here = self._discs
        self._moving = bool(sc.moving_obstacles)
        self._k: int | None = None
        self._ahead: NDArray[np.float64] | None = None
        n_discs = len(sc.obstacles) + len(sc.moving_obstacles)
        self._distance_buffer = np.empty(4 + n_discs)
        #: (px, py, distances) of the last :meth:`distances` (None after set_step)
        self._last_distances: tuple[float, float, NDArray[np.float64]] | None = None
        #: the largest distance a moving disc covers in one step (m), over the steps a run
        #: can ask for (0 without moving obstacles)
        self._moving_step = 0.0
        if self._moving:
            from sim.scenario import REFERENCE_HORIZON_ALLOWANCE

            k = np.arange(sc.steps + 1 + REFERENCE_HORIZON_ALLOWANCE)
            centres = sc.obstacles_at(k)[:, len(sc.obstacles) :, :2]
            moves = np.diff(centres, axis=0)
            self._moving_step = float(np.hypot(moves[..., 0], moves[..., 1]).max(initial=0.0))
        self._sigma_step = position_noise(sc)
        #: κ_e σ_p √t of the escape check, t = 1 ... H (the rollout's allowance; m)
        steps = np.arange(1, (escape_steps or 0) + 1)
        self._escape_spread = float(escape_backoff) * self._sigma_step * np.sqrt(steps)
        self._spread_steps: list[float] = self._escape_spread.tolist()

    def set_step(
        self,
        k: int,
        discs: NDArray[np.float64] | None = None,
        ahead: NDArray[np.float64] | None = None,
    ) -> None:
        """The step k the next decisions are made at (needed with moving obstacles).

        ``discs`` (2, 3, n): every disc at steps k and k + 1 as rows of centre x, centre
        y and radius (the transpose of :meth:`sim.Scenario.obstacles_at`'s, static first),
        when the caller has them tabulated; else they are computed. ``ahead`` (H', n, 3):
        every disc at steps k + 1 ... k + H' (H' >= 1, :meth:`sim.Scenario.obstacles_at`'s
        rows), when tabulated, for the next positions and the escape rollouts. A no-op
        without moving obstacles.
        """
        if not self._moving:
            return
        self._k = int(k)
        self._ahead = ahead
        if discs is None:
            discs = np.swapaxes(self.scenario.obstacles_at(np.array([k, k + 1])), 1, 2)
        self._discs_here = np.ascontiguousarray(discs[0])
        self._discs = np.ascontiguousarray(discs[1])
        self._last_distances = None

    def _positions_clearance(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """The clearance of next positions ``p`` (..., 2), at step k + 1."""
        if not self._moving:  # (sim.Scenario.clearance without its checks: a hot path)
            return geometry_clearance(np.asarray(p, dtype=float), self._bounds, self._static)
        if self._ahead is not None:
            return geometry_clearance(np.asarray(p, dtype=float), self._bounds, self._ahead[0])
        return self.scenario.clearance(p, k=self._current_step() + 1)

    def _current_step(self) -> int:
        if self._k is None:
            raise ValueError(
                "Guard.set_step(k) must be called before the guard's decisions on a scenario "
                "with moving obstacles"
            )
        return self._k

    # --- geometry ------------------------------------------------------------------------
    def distances(self, px: float, py: float) -> NDArray[np.float64]:
        """Signed distances of the point (px, py) to the four walls, then each obstacle
        (a moving one where it is at step k + 1: (px, py) is a next position).

        Read-only: the last point's are kept and returned again for the same point (a
        step asks for its executed control's next position twice: the first-step check,
        then its risk), until :meth:`set_step` moves the discs."""
        last = self._last_distances
        if last is not None and last[0] == px and last[1] == py:
            return last[2]
        d = point_distances(px, py, self._bounds, self._discs, np.empty(len(self._distance_buffer)))
        d.flags.writeable = False
        self._last_distances = (px, py, d)
        return d

    def clearance(self, px: float, py: float) -> float:
        """The clearance of the next position (px, py): the least of :meth:`distances`."""
        return float(self.distances(px, py).min())

    def here_clearance(self, px: float, py: float) -> float:
        """The clearance of the measured position (px, py), moving obstacles at step k."""
        if not self._moving:
            return self.clearance(px, py)
        d = point_distances(px, py, self._bounds, self._discs_here, self._distance_buffer)
        return float(d.min())

    def within_limits(self, controls: NDArray[np.float64]) -> NDArray[np.float64]:
        """``controls`` (..., 2) clipped to the control limits, a new array: the values of
        ``np.clip``, without its wrapper's few microseconds (called at every step)."""
        return np.minimum(np.maximum(controls, self.u_lo), self.u_hi)

    def next_position(self, x: NDArray[np.float64], speed: float) -> tuple[float, float]:
        """The exact noise-free next position from state ``x`` at ``speed`` (clipped)."""
        v = min(max(float(speed), self.u_lo[0]), self.u_hi[0]) * self.dt
        theta = float(x[2])
        return float(x[0]) + v * math.cos(theta), float(x[1]) + v * math.sin(theta)

    def step_risk(self, position: ArrayLike) -> float:
        """Σ over walls and obstacles of Φ(−d / σ_p) at ``position`` (see ``CEC.step_risk``)."""
        p = np.asarray(position, dtype=float)
        d = self.distances(float(p[0]), float(p[1]))
        if self._sigma_step == 0.0:
            return float(np.count_nonzero(d <= 0.0))
        return float(np.sum(ndtr(-d / self._sigma_step)))

    def first_keep(self) -> float:
        """m_1 − margin: the clearance the executed step keeps."""
        return float(self.first_margin) - self.margin

    def step_keep(self, here: float, pressing: bool = False) -> float:
        """The clearance the executed step's exact next position keeps from a robot at
        clearance ``here``: m_1 − margin, or ``here`` when the robot is inside already.

        With ``pressing`` (the plan's second step enters m_1, :meth:`presses`), m_2 −
        margin instead of m_1 − margin (when there is a second step): a robot that waits
        at the edge of m_1 while its plan pushes in is pushed inside by the noise within
        a few steps, where it cannot turn away in time (docs/design/escape.md); one
        step's back-off further out, it stays out of m_1 with the probability of the
        plan's κ.
        """
        second = self.second_margin
        level = second if pressing and math.isfinite(second) else self.first_margin
        return min(float(level) - self.margin, here)

    def presses(self, x: NDArray[np.float64], controls: NDArray[np.float64]) -> bool:
        """Whether the plan ``controls`` (>= 2 rows, within the limits) from state ``x``
        presses into an obstacle or wall: its exact noise-free first or second position is
        inside the first-step back-off m_1 (less the floor), a back-off the plan gives up.
        The first counts too: a plan that runs through a gap its back-offs close has its
        first position inside and its second beyond (docs/design/escape.md). Always False
        without a second step (m_2 = inf)."""
        if len(controls) < 2 or not math.isfinite(self.second_margin):
            return False
        positions = euler_states(x, controls[:2], self.dt)[1:, :2]
        if not self._moving:  # both positions in one call
            there = geometry_clearance(positions, self._bounds, self._static)
            return bool(there.min() < self.first_keep())
        first, second = positions
        if float(self._positions_clearance(first)) < self.first_keep():
            return True
        if self._ahead is not None and len(self._ahead) >= 2:
            there = float(geometry_clearance(second, self._bounds, self._ahead[1]))
        else:
            there = float(self.scenario.clearance(second, k=self._current_step() + 2))
        return there < self.first_keep()

    def _speeds_clearance(
        self, x: NDArray[np.float64], speeds: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The clearances of the exact next positions from state ``x`` at each of
        ``speeds`` (heading unchanged within the step), at step k + 1."""
        heading = np.array([math.cos(x[2]), math.sin(x[2])])
        return self._positions_clearance(x[:2] + self.dt * speeds[:, None] * heading)

    def keeps_first_step(self, x: NDArray[np.float64], speed: float) -> bool:
        """Whether the next position at ``speed`` keeps m_1 − margin (an inaccurate QP's test)."""
        return self.clearance(*self.next_position(x, speed)) >= self.first_keep()

    # --- the chain -----------------------------------------------------------------------
    def choose(
        self,
        x: NDArray[np.float64],
        here: float,
        best: QPResult | None,
        last: QPResult | None,
        plan_controls: Callable[[QPResult], NDArray[np.float64]],
        rescue: Callable[[], QPResult] | None,
        previous: NDArray[np.float64] | None,
        shift: int,
        refs: NDArray[np.float64],
    ) -> Choice:
        """Steps 1-5 of the chain for state ``x`` (clearance ``here``).

        ``best`` and ``last`` are the SQP's usable and last results; ``plan_controls``
        reads a solution's controls (N, 2); ``rescue()`` solves the QP with the rescue
        solver; ``previous`` the last accepted plan's controls, ``shift`` the steps since.
        """
        choice = Choice(None, best, last)
        self.pressing = False
        if best is None and rescue is not None:
            rescued = rescue()
            choice.solve_time = rescued.solve_time
            if rescued.success:
                choice.fallback, choice.result, choice.rescued = Fallback.RESCUE, rescued, True
        if choice.result is not None:
            planned = self.within_limits(plan_controls(choice.result))
            u_first = planned[0]
            there = self.clearance(*self.next_position(x, u_first[0]))
            self.pressing = self.presses(x, planned)
            keep = self.step_keep(here, self.pressing)
            choice.speed = self.slowed(x, u_first, keep, there)
            if choice.speed is not None:  # (below the floor only when v_min > 0 bars standing)
                u_first = np.array([choice.speed, u_first[1]])
                there = self.clearance(*self.next_position(x, choice.speed))
            if not self.first_step_safe(u_first, here, there):
                # Inside m_1 already, the QP traded the first step's clearance floor for
                # later steps (its rows are soft): never execute that; the fallbacks keep
                # the position or move away.
                choice.last, choice.first_step_unsafe = choice.result, True
                choice.result, choice.rescued, choice.speed = None, False, None
        if choice.result is None:
            choice.fallback, choice.controls = self.plan_fallback(x, here, previous, shift, refs)
        elif choice.speed is not None:
            choice.fallback = Fallback.SLOWED
        return choice

    def slowed(
        self, x: NDArray[np.float64], u: NDArray[np.float64], keep: float, there: float
    ) -> float | None:
        """Step 3: a speed for control ``u`` whose next position keeps ``keep``
        (:meth:`step_keep`: min(here, m_1), or m_2 for a plan that presses), when ``u``'s
        does not.

        When the robot starts the step outside m_1 (less the floor) and ``u`` would take
        it inside, or starts inside and ``u`` would take it closer still: the fastest of
        8 speeds from ``u``'s towards standing still whose next position keeps m_1 − the
        floor, or, inside, the robot's own clearance ``here`` (standing still does; if the
        speed limits exclude it, the one that keeps the most clearance). Inside m_1 the
        first step's row cannot be met, and a QP that traded it for later steps would
        otherwise step towards an obstacle from within reach of one step's noise
        (docs/design/escape.md). None when ``u`` may stand. ``there`` is the clearance of
        ``u``'s next position.
        """
        if there >= keep:
            return None
        stand = min(max(0.0, self.u_lo[0]), self.u_hi[0])
        speeds = np.linspace(float(u[0]), stand, 9)[1:]
        clear = self._speeds_clearance(x, speeds)
        ok = clear >= keep
        return float(speeds[int(np.argmax(ok))] if ok.any() else speeds[int(np.argmax(clear))])

    def first_step_safe(self, u: NDArray[np.float64], here: float, there: float) -> bool:
        """Step 3: whether ``u``'s noise-free next position keeps out of the floor.

        Unsafe when it comes within ``margin`` of an obstacle or wall and closer than
        the robot is now; standing still is always safe by this test, so a noise-free
        run that starts in the free space never enters an obstacle.
        """
        if not np.all(np.isfinite(u)):
            return False
        return there >= self.margin or there >= here

    def plan_fallback(
        self,
        x: NDArray[np.float64],
        here: float,
        previous: NDArray[np.float64] | None,
        shift: int,
        refs: NDArray[np.float64],
    ) -> tuple[Fallback, NDArray[np.float64]]:
        """Steps 4-5: the previous plan shifted by ``shift`` steps if safe, else stop.

        "Safe": its next position keeps m_1, or, when the robot is already closer than
        that, does not come closer. The stop turns in place towards the next reference
        point; inside m_1 it also drives at the speed (of a few) that leaves it furthest
        from the obstacles and walls, if that is further than standing still.
        """
        sc = self.scenario
        N = len(refs)
        if previous is not None and shift < N:
            controls = previous[shift:]  # within the limits already
            there = float(self._positions_clearance(euler_states(x, controls[:1], self.dt)[1, :2]))
            if there >= min(self.first_margin, here):
                return Fallback.SHIFTED, np.vstack(
                    [controls, np.repeat(controls[-1:], shift, axis=0)]
                )
        d = refs[0, :2] - x[:2]
        target = math.atan2(d[1], d[0]) if math.hypot(d[0], d[1]) > _NEAR_POINT else refs[0, 2]
        turn = wrap_angle(target - x[2]) / self.dt
        w = float(np.clip(turn if math.isfinite(turn) else 0.0, *sc.w_range))
        v = float(np.clip(0.0, *sc.v_range))
        if here < self.first_margin:
            speeds = np.linspace(sc.v_range[0], sc.v_range[1], 5)
            clear = self._speeds_clearance(x, speeds)
            best = int(np.argmax(clear))
            if clear[best] > float(self._speeds_clearance(x, np.array([v]))[0]):
                v = float(speeds[best])
        controls = np.zeros((N, 2))
        controls[:] = np.clip(0.0, *sc.v_range), 0.0
        controls[0] = v, w
        controls[1:, 1] = np.clip(0.0, *sc.w_range)
        return Fallback.STOP, controls

    def escape_margin(self, x: ArrayLike, controls: ArrayLike) -> NDArray[np.float64] | float:
        """:func:`sim.safety.escape.escape_margins` with κ_e = ``escape_backoff`` (from the
        step k of :meth:`set_step` when the obstacles move)."""
        if not self._moving:
            return escape_margins(self.scenario, x, controls, self.escape_backoff)
        k = self._current_step()
        ahead = self._ahead
        if ahead is not None and len(ahead) < np.shape(controls)[-2]:
            ahead = None  # fewer steps tabulated than the rollout's: computed
        return escape_margins(self.scenario, x, controls, self.escape_backoff, k=k, discs=ahead)

    def escape(
        self, x: NDArray[np.float64], controls: NDArray[np.float64], here: float
    ) -> Escape | None:
        """Step 6: the escape to take instead of ``controls``, or None.

        Only inside m_1 (where the per-step bound no longer holds), or inside m_2 when the
        step's plan presses (:attr:`pressing`: a robot held there by step 3 while its plan
        pushes in is random-walked in by the noise otherwise): the first H =
        ``escape_steps`` controls are rolled out exactly; if the rollout comes within
        κ_e σ_p √t of an obstacle or wall at some step t (:meth:`escape_margin` < 0),
        the candidate that keeps the largest such margin is taken, when it does better
        (of tied ones, the turn towards the open side: :func:`sim.safety.escape.best_escape`).
        (Outside m_1 the check would fight the plan: see docs/design/escape.md.) With
        moving obstacles also outside m_1 when one is within reach (:meth:`moving_near`):
        there a plan that stands still can be run into.
        """
        H = self.escape_steps
        inside = self.second_margin if self.pressing else self.first_margin
        if H is None or (here >= inside and not self._moving):
            return None
        if here >= inside and not self.moving_near(x, controls):
            return None
        seq = np.clip(controls[:H], self.u_lo, self.u_hi)
        if len(seq) < H:
            seq = np.vstack([seq, np.repeat(seq[-1:], H - len(seq), axis=0)])
        own = self._own_margin(x, seq)
        if own >= 0.0:
            return None
        candidates = self.escape_candidates
        margins = self.escape_margin(x, candidates)
        # the rule of step 3 for the step executed now: no first step closer than min(here,
        # m_1 − the floor) when a candidate keeps it (standing still does)
        closer = (
            self._speeds_clearance(x, candidates[:, 0, 0])
            < self.step_keep(here, self.pressing) - _SAME_CLEARANCE
        )
        if not closer.all():
            margins = np.where(closer, -np.inf, margins)
        scale = max(self._sigma_step, MIN_AWAY_SCALE)
        away = away_heading(x[:2], self._bounds, self._discs.T, scale)
        best = best_escape(margins, candidates, float(x[2]), self.dt, away)
        if not margins[best] > own:
            return None
        return Escape(own, float(margins[best]), candidates[best, 0].copy())

    def _own_margin(self, x: NDArray[np.float64], seq: NDArray[np.float64]) -> float:
        """:meth:`escape_margin` of the one sequence ``seq`` (H, 2): with the discs
        tabulated, the same arithmetic without its checks, in scalar arithmetic (it runs
        at every step near a moving disc); else :meth:`escape_margin` itself."""
        ahead = self._ahead
        if not self._moving or ahead is None or len(ahead) < len(seq):
            return float(self.escape_margin(x, seq))
        # the float operations of :func:`sim.model.euler_states` and
        # :func:`sim.geometry.clearance`, in scalar arithmetic (H steps of a few discs;
        # numpy's per-call overhead was most of it)
        dt = self.dt
        xmin, xmax, ymin, ymax = self._bounds
        x0, y0, theta0 = float(x[0]), float(x[1]), float(x[2])
        theta, turned, along_x, along_y = theta0, 0.0, 0.0, 0.0
        worst = math.inf
        steps = zip(seq.tolist(), ahead[: len(seq)].tolist(), self._spread_steps)
        for (v, w), discs, spread in steps:
            along_x += v * math.cos(theta)
            along_y += v * math.sin(theta)
            px, py = x0 + dt * along_x, y0 + dt * along_y
            turned += w
            theta = theta0 + dt * turned
            clear = min(min(px - xmin, xmax - px), min(py - ymin, ymax - py))
            for cx, cy, r in discs:
                dx, dy = px - cx, py - cy
                clear = min(clear, math.sqrt(dx * dx + dy * dy) - r)
            worst = min(worst, clear - spread)
        return worst

    def moving_near(
        self, x: NDArray[np.float64], controls: NDArray[np.float64] | None = None
    ) -> bool:
        """Whether a moving disc can come within m_1 of the rollout of the first H controls.

        With ``controls`` (>= 1 rows; the first H = ``escape_steps``, clipped to the limits
        and the last repeated up to H, as the escape check rolls them out) and the discs
        tabulated (:meth:`set_step`'s ``ahead``): whether for some step t <= H and moving
        disc j, ``|x − c_j(k + t)| − r_j − L_t − κ_e σ_p √t < m_1``, L_t = dt Σ_{s<t} |v_s|
        being the farthest the rollout's position t can be from x; otherwise the disc
        could not bring the rollout's escape margin below m_1 and the check is left to
        the static rule (inside m_1 only). In scalar arithmetic, stopping at the first
        near step (H steps of a few moving discs: numpy's per-call overhead was most of
        the step's escape check). Without them, the coarser bound: a disc's edge nearer
        than H (|v|_max dt + its largest step) + m_1 at step k.
        """
        H = self.escape_steps
        if not self._moving or H is None:
            return False
        n_static = len(self.scenario.obstacles)
        ahead = self._ahead
        if controls is None or ahead is None or len(ahead) < H:
            discs = self._discs_here[:, n_static:]
            edge = (np.hypot(x[0] - discs[0], x[1] - discs[1]) - discs[2]).min()
            reach = H * (self._fastest * self.dt + self._moving_step)
            return bool(edge < reach + self.first_margin)
        lo, hi = float(self.u_lo[0]), float(self.u_hi[0])
        speeds = controls[:H, 0].tolist()
        speeds += speeds[-1:] * (H - len(speeds))
        px, py = float(x[0]), float(x[1])
        keep = self.first_margin
        path = 0.0  # Σ_{s<=t} |v_s|
        for v, spread, discs in zip(speeds, self._spread_steps, ahead[:H, n_static:].tolist()):
            path += abs(min(max(v, lo), hi))
            reach = self.dt * path + spread  # L_t + κ_e σ_p √t
            for cx, cy, r in discs:
                if math.hypot(px - cx, py - cy) - r - reach < keep:
                    return True
        return False

    def finite(self, u: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """Step 7: standing still (within the limits) when ``u`` is not finite, else None."""
        if np.all(np.isfinite(u)):
            return None
        return np.clip(np.zeros(2), self.u_lo, self.u_hi)
