"""The safety filter: the centralized CBF-QP of the paper, pruned and split exactly.

``SafetyFilter.step(snapshot) -> Command`` computes, for every controlled UAV, the velocity
setpoint closest to the nominal command that satisfies every landing and collision row and
the box ``|u_k| <= sigma`` (paper ``eq:cbf_form``; rows in :mod:`gcs.control.rows`).

How a tick is solved (``pruning: true``, the default):

1. Rows that cannot bind anywhere in the box are left out (exact, see ``rows``); candidate
   pairs come from all pairs for small fleets and for large ones from a k-d tree query over
   :func:`~gcs.control.rows.candidate_points` with the radius of
   :func:`~gcs.control.rows.candidate_radius`, each found pair then held to its own radius
   (order 2, :func:`~gcs.control.rows.pair_candidate_radius` from the pair's speeds and the
   fleet's largest radius, tested by :func:`~gcs.control.rows.within_pair_candidate_radius`).
2. UAVs that share no kept row are independent: the QP splits into the connected components
   of the kept pair rows, each solved alone. A component whose rows all hold at its nominal
   commands clipped to the box has that point as its exact optimum and needs no solve; a UAV
   with one row gets the exact closed form (:func:`~gcs.control.solvers.project_halfspace_box`);
   larger components go to the backend.
3. The split is solved first without the kept rows that hold comfortably at the clipped nominal
   commands, then again, component by component, with the rows that answer violates, until none
   is (row generation, exact: ``SafetyFilter._solve_generated``). Rows that could bind somewhere
   in the box but hold at the optimum then no longer join UAVs into large components.

Fleets of at most ``ONE_QP_UP_TO[backend]`` UAVs, and every fleet with ``pruning: false`` (the
paper's formulation), are solved as one QP with a fixed shape (3N variables, N landing rows, every
pair row): rows that are dropped or cannot bind get no lower bound, UAVs that are not
controlled get the bounds ``[0, 0]`` and zero coefficients. For small fleets the split costs more
than it saves, and the answer is the same while every row holds; when the QP fails, the one QP
falls back as a whole; it too needs no solve when every row holds at the clipped nominal
command. With pruning its rows are built, and first checked at the clipped nominal command, by one
compiled kernel (:mod:`gcs.control.small_fleet`): numpy's cost per call dominates there. With DAQP the one QP is
the faster path up to about 20 UAVs (timed on the states of ``safeland bench filter``). With
OSQP the split is already faster from about 4 UAVs (its one-QP pattern has N (N + 1) / 2 dense
rows), but it stays at 8: OSQP answers to its tolerance only, so moving the threshold would move
its commands by up to 1e-6.

Every command is checked before it is returned: the box to 1e-9 on the solver's answer, then
each kept row to 1e-6 on the command as returned (clipped to the box). Larger components are
solved one backend call each and their answers checked all at once. When a component's QP fails
or its answer fails the check, the fallback is:

- ``landing_relaxed``: the landing rows get a slack with weight 1e6 (collision rows and the
  box stay hard);
- ``collisions_relaxed``: when the collision rows cannot all hold inside the box either (UAVs
  already closing faster than their lag lets them turn), every row gets a slack, collision rows
  weighted 1e6 and landing rows 1e2: the command that comes nearest to every collision
  condition, which turns the UAVs apart as hard as the box allows. A zero-velocity command
  would not: a lagging velocity loop keeps the UAVs closing for about ``tau``;
- ``braking``: failing that too (a numerical failure), the component's UAVs are commanded to
  stop (zero velocity).

The status of each UAV is reported per tick; nothing non-finite is ever returned.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from gcs.config import Config, ControlConfig
from gcs.control.barriers import pair_difference, row_dot, row_l1
from gcs.control.nominal import apply_touchdown_descent, nominal_command, touchdown_zone
from gcs.control.rows import (LandingRows, LawGains, PairRows, candidate_points, candidate_radius, landing_rows_relative,
                              pair_rows, rows_that_can_bind, within_pair_candidate_radius)
from gcs.control.snapshot import (STATUS_BRAKING, STATUS_COLLISIONS_RELAXED, STATUS_IDLE, STATUS_LANDING_RELAXED,
                                  STATUS_NAMES, STATUS_OK, Command, Snapshot)
from gcs.control.small_fleet import SmallFleetLaw, SmallFleetTick, Tolerances
from gcs.control.solvers import QpBackend, make_backend, project_halfspace_box

ROW_TOLERANCE = 1e-6
BOX_TOLERANCE = 1e-9
ACTIVE_TOLERANCE = 1e-7
SLACK_WEIGHT = 1e6
LANDING_SLACK_WEIGHT_BESIDE_COLLISIONS = 1e2
SLACK_BOUND = 1e6
ALL_PAIRS_UP_TO = 40
ONE_QP_UP_TO = {"daqp": 20, "osqp": 8}
HELD_FRACTION = 0.1  # row generation starts without rows this far inside, as a fraction of sigma ||c||_1
GENERATION_ROUNDS = 6  # rounds of row generation before the pruned QP is solved with every row
_ONE_QP_UP_TO_OTHER = 8  # for a backend not in ONE_QP_UP_TO
_NO_BOUND = -1e30
_INNER = 1.0 - 1e-12  # the solver sees the box shrunk by this factor, so its answer is inside the true box


class _Box(NamedTuple):
    """``lower <= x <= upper`` (m/s), and the box the solver is given: shrunk by ``_INNER``."""

    lower: np.ndarray
    upper: np.ndarray
    inner_lower: np.ndarray
    inner_upper: np.ndarray

    @classmethod
    def around(cls, half_width: np.ndarray) -> "_Box":
        """The box ``|x| <= half_width``."""
        inner = half_width * _INNER
        return cls(lower=-half_width, upper=half_width, inner_lower=-inner, inner_upper=inner)


class _TickRows(NamedTuple):
    """What a tick's QP is made of, before pruning (world ENU, SI units)."""

    nominal: np.ndarray
    landing: LandingRows
    landing_on: np.ndarray
    zone: np.ndarray
    pairs: PairRows


class _Solution(NamedTuple):
    """A tick's commands with their statuses and check results, and the kept pair rows."""

    velocity: np.ndarray
    status: np.ndarray
    max_violation: float
    active_rows: int
    kept: np.ndarray  # indices of the kept pair rows
    pairs: np.ndarray  # (K, 2) their UAV pairs


class SafetyFilter:
    """The CBF-QP safety filter for a fleet of ``n_uavs`` (pure: no clock, no I/O)."""

    def __init__(self, control: ControlConfig, tau: np.ndarray, backend: QpBackend | None = None,
                 pruning: bool | None = None):
        barrier = control.barrier
        self.control = control
        self.gains = LawGains(order=barrier.order, alpha=barrier.alpha, beta=barrier.beta, rho_l=barrier.rho_l,
                              rho_s=barrier.rho_s, k1=barrier.k1, k2=barrier.k2, sigma=control.sigma_mps,
                              tau=per_axis_tau(tau), tau_fast_ratio=barrier.tau_fast_ratio)
        self.n_uavs = int(self.gains.tau.shape[0])
        self.backend = backend if backend is not None else make_backend(control.solver)
        self.pruning = control.pruning if pruning is None else pruning
        self._one_qp_fleet = (not self.pruning
                              or self.n_uavs <= ONE_QP_UP_TO.get(self.backend.name, _ONE_QP_UP_TO_OTHER))
        if not self.pruning or self.n_uavs <= ALL_PAIRS_UP_TO:
            self._all_i, self._all_j = np.triu_indices(self.n_uavs, k=1)
        if self._one_qp_fleet:
            self._one_qp = _OneQpLayout(self.n_uavs, self._all_i, self._all_j, self.gains.sigma)
        self._box = _Box.around(np.full(3 * self.n_uavs, self.gains.sigma))
        self._unit_weights = np.ones(3 * self.n_uavs)
        self._small = (SmallFleetLaw(control, self.gains, self._all_i, self._all_j, self._one_qp.A,
                                     Tolerances(no_bound=_NO_BOUND, margin=self.backend.margin, box=BOX_TOLERANCE,
                                                row=ROW_TOLERANCE, active=ACTIVE_TOLERANCE))
                       if self.pruning and self._one_qp_fleet else None)

    @classmethod
    def from_config(cls, config: Config, **overrides) -> "SafetyFilter":
        """The filter for a whole config (``tau`` per UAV from the config)."""
        return cls(config.control, uav_tau(config), **overrides)

    # ------------------------------------------------------------------ the tick
    def step(self, snap: Snapshot) -> Command:
        """The safe velocity setpoints for ``snap`` (world ENU, m/s)."""
        solve_before = self.backend.solve_time_s
        if self._small is not None:
            fleet = self._one_qp.masked(snap.controlled.tobytes())
            small = self._small.tick(snap, fleet.kept.size)
            if small is not None:
                return self._step_small(fleet, small, solve_before)
        if not snap.is_finite():
            return self._braking_everyone(snap)
        rows = self._tick_rows(snap)
        if self._one_qp_fleet:
            solution = self._solve_one_qp(rows, snap.controlled)
        else:
            solution = self._solve_pruned(rows, snap.controlled)
        return self._command(solution, rows.nominal, rows.landing.h, rows.zone, rows.pairs.h[solution.kept],
                             solve_before)

    def _step_small(self, fleet: _MaskedFleet, tick: SmallFleetTick, solve_before: float) -> Command:
        """:meth:`step` for a one-QP fleet from the QP :class:`SmallFleetLaw` built."""
        if not fleet.any_controlled:
            solution = self._idle(fleet)
        elif tick.holds:  # the box's nearest point to the nominal command satisfies every row
            solution = self._fixed_qp_solution(fleet, tick.x, STATUS_OK, tick.worst, tick.active)
        else:
            solution = self._solve_small(fleet, tick)
        return self._command(solution, tick.nominal, tick.h_landing, tick.zone, tick.h_pairs, solve_before)

    def _solve_small(self, fleet: _MaskedFleet, tick: SmallFleetTick) -> _Solution:
        """The one QP of ``tick`` solved and checked, with the fallback chain."""
        box, size = fleet.box, tick.target.size
        x, solved = self.backend.solve(tick.target, self._unit_weights[:size], tick.A, tick.lb + self.backend.margin,
                                       box.inner_lower, box.inner_upper)
        if solved:
            accepted, x, worst, active = self._small.settle(x, box.upper)
            if accepted:
                return self._fixed_qp_solution(fleet, x, STATUS_OK, worst, active)
        x, code, gaps = self._fallback(tick.target, tick.A, tick.lb, box, self.n_uavs)
        return self._fixed_qp_solution(fleet, x, code, 0.0, _active(gaps[tick.held]))

    def _command(self, solution: _Solution, nominal: np.ndarray, h_landing: np.ndarray, zone: np.ndarray,
                 h_pairs: np.ndarray, solve_before: float) -> Command:
        """The tick's :class:`Command` (``solve_before``: the backend's solve time before the tick, s)."""
        return Command(
            velocity=solution.velocity, nominal=nominal, status=solution.status, h_landing=h_landing,
            in_touchdown_zone=zone, pairs=solution.pairs, h_pairs=h_pairs, active_rows=solution.active_rows,
            max_violation=solution.max_violation, solve_time_s=self.backend.solve_time_s - solve_before,
        )

    def _tick_rows(self, snap: Snapshot) -> _TickRows:
        """Nominal command, touchdown zone, landing rows and candidate pair rows of ``snap``."""
        touchdown = self.control.touchdown
        barrier = self.control.barrier
        relative_position = snap.position - snap.pad_position
        relative_velocity = snap.velocity - snap.pad_velocity
        landing = landing_rows_relative(self.gains, relative_position, relative_velocity, snap.velocity,
                                        snap.pad_velocity, snap.pad_acceleration)
        zone = touchdown_zone(touchdown, relative_position, landing.axis_distance, relative_velocity, snap.touchdown)
        nominal = apply_touchdown_descent(
            nominal_command(self.control.kp, snap.position, snap.target_position, snap.target_velocity),
            zone, snap.pad_velocity, touchdown.descent_speed_mps)
        landing_on = landing.axis_distance >= barrier.axis_epsilon_m
        landing_on &= snap.controlled
        landing_on &= snap.landing
        if np.count_nonzero(zone):
            landing_on &= ~zone
        radius = snap.radius + barrier.radius_margin_m if barrier.radius_margin_m else snap.radius
        pairs = pair_rows(self.gains, snap.position, snap.velocity, radius, snap.controlled,
                          *self._candidates(snap, radius))
        return _TickRows(nominal=nominal, landing=landing, landing_on=landing_on, zone=zone, pairs=pairs)

    def _solve_one_qp(self, rows: _TickRows, controlled: np.ndarray) -> _Solution:
        """Every UAV and row in one fixed-shape QP (rows that are off get no lower bound)."""
        fleet = self._one_qp.masked(controlled.tobytes())
        if not fleet.any_controlled:
            return self._idle(fleet)
        landing, pairs = rows.landing, rows.pairs
        A = self._one_qp.assemble(landing.a, pairs.ci, pairs.cj)
        held = np.concatenate((rows.landing_on, fleet.pair_on))
        lb = np.where(held, np.concatenate((landing.lb, pairs.lb)), _NO_BOUND)
        target = rows.nominal.ravel() if fleet.all_controlled else np.where(fleet.controlled_axes,
                                                                              rows.nominal.ravel(), 0.0)
        return self._solve_fixed_qp(fleet, target, A, lb, held)

    def _idle(self, fleet: _MaskedFleet) -> _Solution:
        """The one QP's answer when no UAV is controlled: zero commands, every UAV idle."""
        return _Solution(velocity=np.zeros((self.n_uavs, 3)), status=fleet.status[STATUS_IDLE].copy(),
                         max_violation=0.0, active_rows=0, kept=fleet.kept, pairs=fleet.kept_pairs)

    def _solve_fixed_qp(self, fleet: _MaskedFleet, target: np.ndarray, A: np.ndarray, lb: np.ndarray,
                        held: np.ndarray) -> _Solution:
        """Solve and check the fixed-shape QP (``lb`` is ``_NO_BOUND`` where a row is not ``held``)."""
        x, code, gaps = self._solve_with_fallback(target, A, lb, fleet.box, self.n_uavs)
        gaps = gaps[held]
        return self._fixed_qp_solution(fleet, x, code, _worst_violation(gaps) if code == STATUS_OK else 0.0,
                                       _active(gaps))

    def _fixed_qp_solution(self, fleet: _MaskedFleet, x: np.ndarray, code: int, worst: float,
                           active: int) -> _Solution:
        """The fixed-shape QP's answer ``x`` (3N) with status ``code`` for the controlled UAVs."""
        return _Solution(velocity=x.reshape(self.n_uavs, 3), status=fleet.status[code].copy(), max_violation=worst,
                         active_rows=active, kept=fleet.kept, pairs=fleet.kept_pairs)

    def _solve_pruned(self, rows: _TickRows, controlled: np.ndarray) -> _Solution:
        """Leave out the rows that cannot bind, solve the rest split into components, check everything."""
        sigma = self.gains.sigma
        landing, pairs = rows.landing, rows.pairs
        landing_on = rows.landing_on & rows_that_can_bind(landing.lb, sigma, landing.a)
        pair_on = rows_that_can_bind(pairs.lb, sigma, pairs.ci, pairs.cj)
        pair_on &= controlled[pairs.i] | controlled[pairs.j]
        clipped = np.where(controlled[:, None], np.clip(rows.nominal, -sigma, sigma), 0.0)
        velocity, status = self._solve_generated(rows, controlled, landing_on, pair_on, clipped)
        np.clip(velocity, -sigma, sigma, out=velocity)
        kept = np.flatnonzero(pair_on)
        violation, active = self._check(velocity, status, landing, landing_on, pairs, kept)
        return _Solution(velocity=velocity, status=status, max_violation=violation, active_rows=active, kept=kept,
                         pairs=np.stack((pairs.i[kept], pairs.j[kept]), axis=1))

    def _solve_generated(self, rows: _TickRows, controlled: np.ndarray, landing_on: np.ndarray, pair_on: np.ndarray,
                         clipped: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Commands and statuses for the QP of the rows ``landing_on`` and ``pair_on``, by row generation (exact).

        The first round leaves out the rows that hold at the box-clipped nominal commands ``clipped``
        with room to spare (a gap of at least ``HELD_FRACTION`` of ``sigma ||c||_1``, how far a box
        command can move the row's value from its value at zero); each later round adds the rows the previous answer violates (within the
        backend's margin) and solves again the components they join. A round's QP has a subset of the
        rows, so its feasible set contains the whole QP's: once its optimum satisfies every row it is the
        whole QP's optimum (which rows start out only changes how many rounds that takes). A round in
        which some component falls back, or more than ``GENERATION_ROUNDS`` rounds, solves with every row.
        Rows that can bind somewhere in the box but not at the optimum are many under a lag range
        (``tau_fast_ratio`` < 1, larger candidate radii) and would otherwise join the fleet into large
        components.
        """
        landing, pairs, margin = rows.landing, rows.pairs, self.backend.margin
        every = _KeptRows.gather(landing, landing_on, pairs, pair_on, controlled)
        reach = np.bincount(every.end_row, weights=row_l1(every.end_coefficient), minlength=every.lb.size)
        held = every.gaps(clipped) >= np.maximum(margin, HELD_FRACTION * self.gains.sigma * reach)
        n_controlled = np.count_nonzero(controlled)
        velocity, status = self._solve_rows(rows, controlled, every.select(np.flatnonzero(~held), landing_on, pair_on),
                                            clipped)
        for _ in range(GENERATION_ROUNDS):
            if np.count_nonzero(status == STATUS_OK) != n_controlled:
                break
            violated = (every.gaps(velocity) < margin) & held
            if not np.count_nonzero(violated):
                return velocity, status
            held &= ~violated
            # only the components of the grown row set that hold a new row change
            landing_w, pair_w = every.select(np.flatnonzero(~held), landing_on, pair_on)
            both = pair_w & controlled[pairs.i] & controlled[pairs.j]
            label = connected_labels(controlled.size, pairs.i[both], pairs.j[both])
            touched = np.zeros(controlled.size, dtype=bool)
            touched[label[every.end_uav[violated[every.end_row]]]] = True
            changed = touched[label]
            pair_w &= (changed[pairs.i] & controlled[pairs.i]) | (changed[pairs.j] & controlled[pairs.j])
            again, again_status = self._solve_rows(rows, controlled, (landing_w & changed, pair_w), clipped)
            velocity[changed], status[changed] = again[changed], again_status[changed]
        return self._solve_rows(rows, controlled, (landing_on, pair_on), clipped)

    def _solve_rows(self, rows: _TickRows, controlled: np.ndarray, on: tuple[np.ndarray, np.ndarray],
                    clipped: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Commands and statuses of the split QP of the landing rows ``on[0]`` and the pair rows ``on[1]``."""
        velocity = clipped.copy()
        status = np.where(controlled, np.int8(STATUS_OK), np.int8(STATUS_IDLE))
        self._solve_split(rows.nominal, _KeptRows.gather(rows.landing, on[0], rows.pairs, on[1], controlled),
                          velocity, status)
        return velocity, status

    # ------------------------------------------------------------------ pieces
    def _candidates(self, snap: Snapshot, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pairs that might bind: all pairs for small fleets, a k-d tree query otherwise."""
        if not self.pruning or self.n_uavs <= ALL_PAIRS_UP_TO:
            return self._all_i, self._all_j
        speed = np.sqrt(row_dot(snap.velocity, snap.velocity))
        reach = candidate_radius(self.gains, float(radius.max()), float(speed.max()))
        points = candidate_points(self.gains, snap.position, snap.velocity)
        found = cKDTree(points).query_pairs(reach, output_type="ndarray")
        if found.shape[0] == 0:
            return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
        i, j = np.ascontiguousarray(found[:, 0]), np.ascontiguousarray(found[:, 1])
        if self.gains.order == 1:
            return i, j
        # the radius of each found pair from its own speeds (order 2's is tens of metres for a fast fleet)
        difference = pair_difference(points, i, j)
        near = within_pair_candidate_radius(self.gains, row_dot(difference, difference), 2.0 * float(radius.max()),
                                            speed.take(i) + speed.take(j))
        return i[near], j[near]

    def _solve_split(self, nominal: np.ndarray, kept: _KeptRows, velocity: np.ndarray, status: np.ndarray) -> None:
        """Solve the connected components of the kept rows independently (exactly equivalent).

        A component of one UAV with one row gets the closed form; the others go to the backend.
        Writes the commands and statuses of the UAVs that have rows.
        """
        n = velocity.shape[0]
        label = connected_labels(n, *kept.links())
        row_label = kept.row_labels(label)
        row_count = np.bincount(row_label, minlength=n)
        # a component whose rows all hold at its box-clipped nominal commands (``velocity`` now) is solved
        needs_qp = np.bincount(row_label, weights=kept.gaps(velocity) < self.backend.margin, minlength=n) > 0
        single = np.flatnonzero((np.bincount(label, minlength=n)[row_label] == 1) & (row_count[row_label] == 1)
                                & needs_qp[row_label])
        if single.size:
            end = kept.an_end[single]
            uav = kept.end_uav[end]
            u, feasible = project_halfspace_box(nominal.take(uav, axis=0), kept.end_coefficient.take(end, axis=0),
                                                kept.lb.take(single), self.gains.sigma)
            velocity[uav[feasible]] = u[feasible]
            needs_qp[label[uav[feasible]]] = False  # infeasible ones go to the backend, with the fallback
        if np.count_nonzero(needs_qp):
            self._solve_blocks(nominal, kept.blocks(label, row_label, needs_qp), velocity, status)

    def _solve_blocks(self, nominal: np.ndarray, blocks: _Blocks, velocity: np.ndarray, status: np.ndarray) -> None:
        """One backend call per block, every answer checked at once, the fallback where a check fails."""
        target = nominal.take(blocks.members, axis=0).ravel()
        box = self._box
        x, solved = self.backend.solve_blocks(target, blocks.A, blocks.lb + self.backend.margin,
                                              box.inner_upper[:target.size], blocks.x_at, blocks.row_at)
        solved &= np.maximum.reduceat(np.abs(x), blocks.x_at[:-1]) <= self.gains.sigma + BOX_TOLERANCE
        np.minimum(np.maximum(x, box.lower[:x.size]), box.upper[:x.size], out=x)
        solved &= np.minimum.reduceat(blocks.gaps(x), blocks.row_at[:-1]) >= -ROW_TOLERANCE
        velocity[blocks.members] = x.reshape(-1, 3)
        for k in np.flatnonzero(~solved).tolist():
            members, A, lb = blocks.block(k)
            fallback, code, _ = self._fallback(nominal[members].ravel(), A, lb, box, blocks.n_landing[k])
            velocity[members] = fallback.reshape(-1, 3)
            status[members] = code

    def _solve_with_fallback(self, target: np.ndarray, A: np.ndarray, lb: np.ndarray, box: _Box,
                             n_landing: int) -> tuple[np.ndarray, int, np.ndarray]:
        """``argmin ||x - target||^2 s.t. A x >= lb`` in ``box``, checked, with the fallback chain.

        The first ``n_landing`` rows of ``A`` are landing rows (relaxed first); ``box`` may be
        longer than ``x`` (its head is used). Returns the command (clipped to the box), its status
        code and its row gaps ``A x - lb``.
        """
        size = target.size
        x = np.minimum(np.maximum(target, box.lower[:size]), box.upper[:size])
        gaps = A @ x - lb
        if np.minimum.reduce(gaps) >= self.backend.margin:  # the box's nearest point satisfies every row
            return x, STATUS_OK, gaps
        x, solved = self.backend.solve(target, self._unit_weights[:size], A, lb + self.backend.margin,
                                       box.inner_lower[:size], box.inner_upper[:size])
        if solved and self._in_box(x):
            x = np.minimum(np.maximum(x, box.lower[:size]), box.upper[:size])
            gaps = A @ x - lb
            if _rows_hold(gaps):
                return x, STATUS_OK, gaps
        return self._fallback(target, A, lb, box, n_landing)

    def _fallback(self, target: np.ndarray, A: np.ndarray, lb: np.ndarray, box: _Box,
                  n_landing: int) -> tuple[np.ndarray, int, np.ndarray]:
        """After a failed solve: the landing rows relaxed, else every row relaxed, else braking.

        Arguments and result as for :meth:`_solve_with_fallback`.
        """
        size, n_rows = target.size, A.shape[0]
        if n_landing:
            slack_weight = np.zeros(n_rows)
            slack_weight[:n_landing] = SLACK_WEIGHT
            x = self._solve_relaxed(target, A, lb, box, slack_weight)
            if x is not None:
                gaps = A @ x - lb
                if _rows_hold(gaps[n_landing:]):
                    return x, STATUS_LANDING_RELAXED, gaps
        if n_rows > n_landing:
            slack_weight = np.full(n_rows, SLACK_WEIGHT)
            slack_weight[:n_landing] = LANDING_SLACK_WEIGHT_BESIDE_COLLISIONS
            x = self._solve_relaxed(target, A, lb, box, slack_weight)
            if x is not None:
                return x, STATUS_COLLISIONS_RELAXED, A @ x - lb
        return np.zeros(size), STATUS_BRAKING, -lb

    def _solve_relaxed(self, target: np.ndarray, A: np.ndarray, lb: np.ndarray, box: _Box,
                       slack_weight: np.ndarray) -> np.ndarray | None:
        """The QP with a non-negative slack on every row whose ``slack_weight`` is positive.

        Minimises ``|x - target|^2 + sum(slack_weight * s^2)`` subject to ``A x + s >= lb`` and the
        box; returns ``x`` clipped to the box (the answer may be approximate), or None when the
        backend fails.
        """
        size = target.size
        soft = np.flatnonzero(slack_weight)
        slack = np.zeros((A.shape[0], soft.size))
        slack[soft, np.arange(soft.size)] = 1.0
        x, solved = self.backend.solve(
            np.concatenate((target, np.zeros(soft.size))),
            np.concatenate((self._unit_weights[:size], slack_weight[soft])), np.hstack((A, slack)),
            lb + self.backend.margin, np.concatenate((box.inner_lower[:size], np.zeros(soft.size))),
            np.concatenate((box.inner_upper[:size], np.full(soft.size, SLACK_BOUND))), approximate=True)
        if not (solved and np.isfinite(x[:size]).all()):
            return None
        return np.minimum(np.maximum(x[:size], box.lower[:size]), box.upper[:size])

    def _in_box(self, x: np.ndarray) -> bool:
        """True when ``x`` (not empty) is finite and inside ``|x| <= sigma`` to 1e-9 (NaN fails the comparison)."""
        return bool(np.maximum.reduce(np.abs(x)) <= self.gains.sigma + BOX_TOLERANCE)

    def _check(self, velocity: np.ndarray, status: np.ndarray, landing: LandingRows, landing_on: np.ndarray,
               pairs: PairRows, kept: np.ndarray) -> tuple[float, int]:
        """Verify the commands of every UAV reported ``ok`` on the kept rows; brake any that fail.

        Returns the largest row or box violation among ``ok`` UAVs (after braking the failures)
        and the number of kept rows active at the solution.
        """
        ok = status == STATUS_OK
        trusted = ok | (status == STATUS_IDLE)  # a pair row is checked where no end fell back
        i, j = pairs.i.take(kept), pairs.j.take(kept)
        landing_gap = row_dot(landing.a, velocity) - landing.lb
        pair_gap = (row_dot(pairs.ci.take(kept, axis=0), velocity.take(i, axis=0))
                    + row_dot(pairs.cj.take(kept, axis=0), velocity.take(j, axis=0)) - pairs.lb.take(kept))
        landing_checked = landing_on & ok
        pair_checked = trusted[i] & trusted[j]
        failed = landing_checked & (landing_gap < -ROW_TOLERANCE)
        bad_pairs = pair_checked & (pair_gap < -ROW_TOLERANCE)
        failed[i[bad_pairs]] = True
        failed[j[bad_pairs]] = True
        failed &= ok
        worst = 0.0
        if np.count_nonzero(failed):
            velocity[failed] = 0.0
            status[failed] = STATUS_BRAKING
        else:
            gaps = np.concatenate((landing_gap[landing_checked], pair_gap[pair_checked]))
            worst = _worst_violation(gaps)
        box = float(max(0.0, np.abs(velocity).max() - self.gains.sigma)) if velocity.size else 0.0
        active = int(np.count_nonzero(np.abs(landing_gap[landing_on]) < ACTIVE_TOLERANCE)
                     + np.count_nonzero(np.abs(pair_gap) < ACTIVE_TOLERANCE))
        return max(worst, box), active

    def _braking_everyone(self, snap: Snapshot) -> Command:
        n = snap.n_uavs
        status = np.where(snap.controlled, STATUS_BRAKING, STATUS_IDLE).astype(np.int8)
        zeros = np.zeros((n, 3))
        return Command(velocity=zeros, nominal=zeros.copy(), status=status, h_landing=np.zeros(n),
                       in_touchdown_zone=np.zeros(n, dtype=bool))


def per_axis_tau(tau: np.ndarray) -> np.ndarray:
    """``tau`` as (N, 3) per world axis from (N,) (same on every axis), (N, 2) (horizontal, vertical) or (N, 3)."""
    tau = np.asarray(tau, dtype=float)
    if tau.ndim == 1:
        return np.repeat(tau[:, None], 3, axis=1)
    if tau.shape[1] == 2:
        return tau[:, [0, 0, 1]]
    return tau


def uav_tau(config: Config) -> np.ndarray:
    """Each UAV's velocity-loop time constants (N, 3), s, from ``uavs[*].tau_s``."""
    return per_axis_tau(np.array([[u.tau_s, u.tau_s] if isinstance(u.tau_s, float) else list(u.tau_s)
                                  for u in config.uavs]))


def _offsets(counts: np.ndarray) -> np.ndarray:
    """``[0, c0, c0 + c1, ...]``: where each of consecutive runs of ``counts`` starts, and the total."""
    at = np.zeros(counts.size + 1, dtype=int)
    np.cumsum(counts, out=at[1:])
    return at


def _rows_hold(gaps: np.ndarray) -> bool:
    """True when every row gap ``A x - lb`` is at least ``-1e-6``."""
    return gaps.size == 0 or bool(np.minimum.reduce(gaps) >= -ROW_TOLERANCE)


def _worst_violation(gaps: np.ndarray) -> float:
    """``max(0, -min(gaps))``: how far the worst row is violated (0 when all hold or there are none)."""
    return float(max(0.0, -np.minimum.reduce(gaps))) if gaps.size else 0.0


def _active(gaps: np.ndarray) -> int:
    """How many rows hold with equality (a gap within ``ACTIVE_TOLERANCE`` of zero)."""
    return int(np.count_nonzero(np.abs(gaps) < ACTIVE_TOLERANCE))


def _end_gaps(end_row: np.ndarray, end_of: np.ndarray, end_coefficient: np.ndarray, lb: np.ndarray,
              x: np.ndarray) -> np.ndarray:
    """``A x - lb`` of rows stored by their ends: end ``e`` adds ``end_coefficient[e] . x[end_of[e]]`` to row
    ``end_row[e]`` (``x`` (M, 3), one command per member)."""
    values = row_dot(end_coefficient, x.take(end_of, axis=0))
    return np.bincount(end_row, weights=values, minlength=lb.size) - lb


@dataclass(frozen=True)
class _Blocks:
    """The dense QPs of several components, back to back; landing rows first in each block.

    Block ``k`` is ``A[k] x >= lb[row_at[k]:row_at[k+1]]`` over the commands
    ``x[x_at[k]:x_at[k+1]]`` of ``members[x_at[k] // 3:x_at[k+1] // 3]``, its first
    ``n_landing[k]`` rows landing rows. End ``e`` of a row puts ``end_coefficient[e]`` on member
    ``end_member[e]`` in row ``end_row[e]`` (indices into ``members`` and ``lb``).
    """

    members: np.ndarray
    A: list[np.ndarray]
    lb: np.ndarray
    x_at: list[int]
    row_at: list[int]
    n_landing: list[int]
    end_row: np.ndarray
    end_member: np.ndarray
    end_coefficient: np.ndarray

    def block(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(members, A, lb)`` of block ``k``."""
        return (self.members[self.x_at[k] // 3:self.x_at[k + 1] // 3], self.A[k],
                self.lb[self.row_at[k]:self.row_at[k + 1]])

    def gaps(self, x: np.ndarray) -> np.ndarray:
        """``A x - lb`` of every row of every block for the stacked commands ``x``."""
        return _end_gaps(self.end_row, self.end_member, self.end_coefficient, self.lb, x.reshape(-1, 3))


@dataclass(frozen=True)
class _KeptRows:
    """The kept rows of a pruned tick as one table: landing rows ``[0, n_landing)``, then pair rows.

    A row has one or two *ends*: a controlled UAV and its 3 coefficients in the row (an obstacle
    has no decision variable and so no end). ``an_end[r]`` is one end of row ``r``.
    """

    lb: np.ndarray
    n_landing: int
    end_row: np.ndarray
    end_uav: np.ndarray
    end_coefficient: np.ndarray
    an_end: np.ndarray
    link_i: np.ndarray
    link_j: np.ndarray

    @classmethod
    def gather(cls, landing: LandingRows, landing_on: np.ndarray, pairs: PairRows, pair_on: np.ndarray,
               controlled: np.ndarray) -> "_KeptRows":
        """The table of the landing rows where ``landing_on`` and the pair rows where ``pair_on``."""
        l_rows = np.flatnonzero(landing_on)
        p_rows = np.flatnonzero(pair_on)
        i, j = pairs.i[p_rows], pairs.j[p_rows]
        i_on, j_on = controlled[i], controlled[j]
        pair_row = l_rows.size + np.arange(p_rows.size)
        end_row = np.concatenate((np.arange(l_rows.size), pair_row[i_on], pair_row[j_on]))
        an_end = np.empty(l_rows.size + p_rows.size, dtype=int)
        an_end[end_row] = np.arange(end_row.size)
        both = i_on & j_on
        return cls(
            lb=np.concatenate((landing.lb[l_rows], pairs.lb[p_rows])), n_landing=l_rows.size, end_row=end_row,
            end_uav=np.concatenate((l_rows, i[i_on], j[j_on])),
            end_coefficient=np.concatenate((landing.a.take(l_rows, axis=0), pairs.ci.take(p_rows[i_on], axis=0),
                                            pairs.cj.take(p_rows[j_on], axis=0))),
            an_end=an_end, link_i=i[both], link_j=j[both])

    def select(self, rows: np.ndarray, landing_on: np.ndarray, pair_on: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The masks ``(landing, pair)`` of :meth:`gather` that keep only the table's ``rows`` of ``landing_on``
        and ``pair_on`` (the masks this table was gathered with)."""
        landing, pair = np.zeros_like(landing_on), np.zeros_like(pair_on)
        landing[np.flatnonzero(landing_on)[rows[rows < self.n_landing]]] = True
        pair[np.flatnonzero(pair_on)[rows[rows >= self.n_landing] - self.n_landing]] = True
        return landing, pair

    def gaps(self, velocity: np.ndarray) -> np.ndarray:
        """``a . u - lb`` of every row for the commands ``velocity`` (N, 3) of every UAV."""
        return _end_gaps(self.end_row, self.end_uav, self.end_coefficient, self.lb, velocity)

    def row_labels(self, label: np.ndarray) -> np.ndarray:
        """The component label of each row (the one of its ends, which agree)."""
        row_label = np.empty(self.lb.size, dtype=label.dtype)
        row_label[self.end_row] = label[self.end_uav]
        return row_label

    def blocks(self, label: np.ndarray, row_label: np.ndarray, chosen: np.ndarray) -> _Blocks:
        """The dense QPs of the components whose label is ``chosen``, in label order.

        All blocks are filled by one scatter into one buffer; members and rows keep their
        ascending order inside a block (so landing rows come first).
        """
        n = label.size
        # members and rows of the chosen components, grouped by component
        members = np.flatnonzero(chosen[label])
        members = members[np.argsort(label[members], kind="stable")]
        rows = np.flatnonzero(chosen[row_label])
        rows = rows[np.argsort(row_label[rows], kind="stable")]
        components = np.flatnonzero(chosen)
        size = np.bincount(label[members], minlength=n)[components]
        height = np.bincount(row_label[rows], minlength=n)[components]
        member_at = _offsets(size)
        row_at = _offsets(height)
        entry_at = _offsets(3 * size * height)
        # where each end's 3 coefficients go: its block, its row in the block, its member's columns
        block_of = np.empty(n, dtype=int)
        block_of[components] = np.arange(components.size)
        position = np.empty(n, dtype=int)  # of each member in `members`
        position[members] = np.arange(members.size)
        row_position = np.empty(self.lb.size, dtype=int)
        row_position[rows] = np.arange(rows.size)
        ends = np.flatnonzero(chosen[row_label[self.end_row]])
        end_row = row_position[self.end_row[ends]]
        end_member = position[self.end_uav[ends]]
        block = block_of[row_label[self.end_row[ends]]]
        start = (entry_at[block] + (end_row - row_at[block]) * (3 * size[block])
                 + 3 * (end_member - member_at[block]))
        coefficient = self.end_coefficient.take(ends, axis=0)
        entries = np.zeros(entry_at[-1])
        entries[start[:, None] + np.arange(3)] = coefficient
        return _Blocks(
            members=members, A=[entries[e0:e1].reshape(-1, 3 * m) for e0, e1, m in
                                zip(entry_at[:-1].tolist(), entry_at[1:].tolist(), size.tolist())],
            lb=self.lb[rows], x_at=(3 * member_at).tolist(), row_at=row_at.tolist(),
            n_landing=np.bincount(row_label[:self.n_landing], minlength=n)[components].tolist(),
            end_row=end_row, end_member=end_member, end_coefficient=coefficient)

    def links(self) -> tuple[np.ndarray, np.ndarray]:
        """The UAV pairs joined by a row with two controlled ends (what couples the QP)."""
        return self.link_i, self.link_j


@dataclass(frozen=True)
class _MaskedFleet:
    """What the fixed-shape QP needs from one pattern of controlled UAVs."""

    any_controlled: bool
    all_controlled: bool
    pair_on: np.ndarray  # (P,) pair rows that constrain a command
    kept: np.ndarray  # their indices
    kept_pairs: np.ndarray  # (K, 2) their UAV pairs
    controlled_axes: np.ndarray  # (3N,) command entries that are decision variables
    box: _Box  # |x| <= sigma, or x = 0 for an obstacle
    status: tuple[np.ndarray, ...]  # status[code]: (N,) int8, code for the controlled UAVs, idle for the others


class _OneQpLayout:
    """The fixed-shape QP of small fleets (and of ``pruning: false``): N landing rows, then every pair row.

    Knows where each coefficient goes and, per pattern of controlled UAVs (cached: it changes
    only when a UAV lands or its data goes stale), the box and the usable pair rows.
    """

    def __init__(self, n: int, i: np.ndarray, j: np.ndarray, sigma: float):
        cols = 3 * n
        span = np.arange(3)
        self.A = np.zeros((n + i.size, cols))
        self._flat = self.A.reshape(-1)
        self.landing_at = ((np.arange(n) * cols)[:, None] + 3 * np.arange(n)[:, None] + span).ravel()
        pair_rows_at = ((n + np.arange(i.size)) * cols)[:, None]
        self.pair_i_at = (pair_rows_at + 3 * i[:, None] + span).ravel()
        self.pair_j_at = (pair_rows_at + 3 * j[:, None] + span).ravel()
        self._i, self._j, self._sigma = i, j, sigma
        self.masked = functools.lru_cache(maxsize=16)(self._masked)

    def assemble(self, a: np.ndarray, ci: np.ndarray, cj: np.ndarray) -> np.ndarray:
        """The dense ``A`` from the landing coefficients ``a`` (N, 3) and pair coefficients (P, 3).

        ``A`` is one buffer, rewritten by the next call (its other entries stay zero): use it within the tick.
        """
        self._flat[self.landing_at] = a.ravel()
        self._flat[self.pair_i_at] = ci.ravel()
        self._flat[self.pair_j_at] = cj.ravel()
        return self.A

    def _masked(self, controlled_bytes: bytes) -> _MaskedFleet:
        """The constants for ``controlled`` given as ``controlled.tobytes()`` (hashable, for the cache)."""
        controlled = np.frombuffer(controlled_bytes, dtype=bool)
        pair_on = controlled[self._i] | controlled[self._j]
        kept = np.flatnonzero(pair_on)
        return _MaskedFleet(any_controlled=bool(controlled.any()), all_controlled=bool(controlled.all()),
                            pair_on=pair_on, kept=kept,
                            kept_pairs=np.stack((self._i[kept], self._j[kept]), axis=1),
                            controlled_axes=np.repeat(controlled, 3),
                            box=_Box.around(np.repeat(np.where(controlled, self._sigma, 0.0), 3)),
                            status=tuple(np.where(controlled, code, STATUS_IDLE).astype(np.int8)
                                         for code in range(len(STATUS_NAMES))))


def connected_labels(n: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Component label (the smallest member index) of each of ``n`` nodes joined by edges ``(i, j)``.

    Min-label propagation with pointer jumping, vectorized: at the fixed point every edge joins
    equal labels and every label is its own label, so each component carries one label.
    """
    label = np.arange(n)
    if i.size == 0:
        return label
    while True:
        lowest = np.minimum(label[i], label[j])
        new = label.copy()
        np.minimum.at(new, i, lowest)
        np.minimum.at(new, j, lowest)
        new = new[new]
        if np.array_equal(new, label):
            return label
        label = new
