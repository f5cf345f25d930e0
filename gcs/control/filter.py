"""The safety filter: the centralized CBF-QP of the paper, pruned and split exactly.

``SafetyFilter.step(snapshot) -> Command`` computes, for every controlled UAV, the velocity
setpoint closest to the nominal command that satisfies every landing and collision row and
the box ``|u_k| <= sigma`` (paper ``eq:cbf_form``; rows in :mod:`gcs.control.rows`).

How a tick is solved (``pruning: true``, the default):

1. Rows that cannot bind anywhere in the box are left out (exact, see ``rows``); the pair rows
   that can bind are found and built in one compiled pass (:mod:`gcs.control.kept_pairs`: a grid
   over :func:`~gcs.control.rows.candidate_points` with the radius of
   :func:`~gcs.control.rows.candidate_radius`, each found pair then held to its own radius
   (order 2, :func:`~gcs.control.rows.pair_candidate_radius` from the pair's speeds and the
   fleet's largest radius).
2. UAVs that share no kept row are independent: the QP splits into the connected components
   of the kept pair rows, each solved alone. A component whose rows all hold at its nominal
   commands clipped to the box has that point as its exact optimum and needs no solve; a UAV
   with one row gets the exact closed form (:func:`~gcs.control.split.project_one_halfspace_box`);
   larger components go to the backend (compiled bookkeeping: :mod:`gcs.control.split`).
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
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from gcs.config import Config, ControlConfig
from gcs.control.kept_pairs import kept_pair_rows
from gcs.control.nominal import apply_touchdown_descent, climb_gate, nominal_command, touchdown_zone
from gcs.control.rows import LandingRows, LawGains, PairRows, landing_rows_relative, pair_rows, rows_that_can_bind
from gcs.control.snapshot import (STATUS_BRAKING, STATUS_COLLISIONS_RELAXED, STATUS_IDLE, STATUS_LANDING_RELAXED,
                                  STATUS_NAMES, STATUS_OK, Command, Snapshot)
from gcs.control.small_fleet import SmallFleetLaw, SmallFleetTick, Tolerances
from gcs.control.solvers import QpBackend, make_backend
from gcs.control.split import Blocks, RowTable, block_answers, check_rows, grown_rows, held_rows, split

ROW_TOLERANCE = 1e-6
BOX_TOLERANCE = 1e-9
ACTIVE_TOLERANCE = 1e-7
SLACK_WEIGHT = 1e6
LANDING_SLACK_WEIGHT_BESIDE_COLLISIONS = 1e2
SLACK_BOUND = 1e6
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


class RowMargins(NamedTuple):
    """How far a command meets the rows of one snapshot (see :meth:`SafetyFilter.row_margins`).

    landing : (N,) ``a_k . u_k - lb_k`` of each UAV's landing row, ``inf`` where the row is off.
    pair_i, pair_j : (P,) the UAV indices of each pair row.
    pair : (P,) ``c_i . u_i + c_j . u_j - lb`` of each pair row.
    box : (N,) ``sigma - max |u_k|``, m/s. Negative: the row or the box is broken.
    """

    landing: np.ndarray
    pair_i: np.ndarray
    pair_j: np.ndarray
    pair: np.ndarray
    box: np.ndarray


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
        self.control = control
        self.gains = LawGains.of(control, per_axis_tau(tau))
        self.n_uavs = int(self.gains.tau.shape[0])
        self.backend = backend if backend is not None else make_backend(control.solver)
        self.pruning = control.pruning if pruning is None else pruning
        self._one_qp_fleet = (not self.pruning
                              or self.n_uavs <= ONE_QP_UP_TO.get(self.backend.name, _ONE_QP_UP_TO_OTHER))
        if self._one_qp_fleet:
            self._all_i, self._all_j = np.triu_indices(self.n_uavs, k=1)
            self._one_qp = _OneQpLayout(self.n_uavs, self._all_i, self._all_j, self.gains.sigma)
        self._box = _Box.around(np.full(3 * self.n_uavs, self.gains.sigma))
        self._unit_weights = np.ones(3 * self.n_uavs)
        self._small = (SmallFleetLaw(control, self.gains, self._all_i, self._all_j, self._one_qp.A,
                                     Tolerances(no_bound=_NO_BOUND, margin=self.backend.margin, box=BOX_TOLERANCE,
                                                row=ROW_TOLERANCE, active=ACTIVE_TOLERANCE))
                       if self.pruning and self._one_qp_fleet else None)
        if not self._one_qp_fleet:
            self.step(_crossing_pair(self.n_uavs))  # compiles (or loads) the pruned path's kernels now, not in a tick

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

    def row_margins(self, snap: Snapshot, velocity: np.ndarray) -> RowMargins:
        """How far the command ``velocity`` ((N, 3) world ENU, m/s) meets each row the filter imposes
        on ``snap``, without solving: for a command the filter did not choose (``safeland replay
        --shadow``). The rows are the numpy reference rows (``gcs.control.rows``); for a fleet
        solved in pieces only the pair rows that can bind inside the box are there.
        """
        rows = self._tick_rows(snap)
        pairs = rows.pairs
        landing = np.where(rows.landing_on, np.einsum("ij,ij->i", rows.landing.a, velocity) - rows.landing.lb, np.inf)
        pair = (np.einsum("ij,ij->i", pairs.ci, velocity[pairs.i]) + np.einsum("ij,ij->i", pairs.cj, velocity[pairs.j])
                - pairs.lb)
        return RowMargins(landing=landing, pair_i=pairs.i, pair_j=pairs.j, pair=pair,
                          box=self.gains.sigma - np.abs(velocity).max(axis=1, initial=0.0))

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
        gate = climb_gate(landing.h, self.control.climb_band_m, snap.landing & ~zone)
        nominal = apply_touchdown_descent(
            nominal_command(self.control.kp, snap.position, snap.target_position, snap.target_velocity,
                            math.radians(self.control.nominal_turn_deg), gate),
            zone, snap.pad_velocity, touchdown.descent_speed_mps)
        landing_on = landing.axis_distance >= self.gains.shape.axis_epsilon
        landing_on &= snap.controlled
        landing_on &= snap.landing
        if np.count_nonzero(zone):
            landing_on &= ~zone
        radius = snap.radius + barrier.radius_margin_m if barrier.radius_margin_m else snap.radius
        pairs = self._pair_rows(snap, radius)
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
        landing, pairs = rows.landing, rows.pairs  # pairs: only the rows that can bind (kept_pair_rows)
        landing_on = rows.landing_on & rows_that_can_bind(landing.lb, sigma, landing.a)
        table = RowTable.gather(landing, landing_on, pairs, controlled)
        # C order throughout: the kernels are compiled for it (another layout would compile them again)
        nominal = np.ascontiguousarray(rows.nominal)
        clipped = np.ascontiguousarray(np.where(controlled[:, None], np.clip(nominal, -sigma, sigma), 0.0))
        velocity, status = self._solve_generated(nominal, table, controlled, clipped)
        np.clip(velocity, -sigma, sigma, out=velocity)
        violation, active = self._check(velocity, status, table)
        return _Solution(velocity=velocity, status=status, max_violation=violation, active_rows=active,
                         kept=np.arange(pairs.i.size), pairs=np.stack((pairs.i, pairs.j), axis=1))

    def _solve_generated(self, nominal: np.ndarray, table: RowTable, controlled: np.ndarray,
                         clipped: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Commands and statuses for the QP of the table's rows, by row generation (exact).

        The first round leaves out the rows that hold at the box-clipped nominal commands ``clipped``
        with room to spare (a gap of at least ``HELD_FRACTION`` of ``sigma ||c||_1``, how far a box
        command can move the row's value from its value at zero); each later round adds the rows the
        previous answer violates (within the backend's margin) and solves again the components of the
        grown row set that hold a new row. A round's QP has a subset of the rows, so its feasible set
        contains the whole QP's: once its optimum satisfies every row it is the whole QP's optimum (which
        rows start out only changes how many rounds that takes). A round in which some component falls
        back, or more than ``GENERATION_ROUNDS`` rounds, solves with every row. Rows that can bind
        somewhere in the box but not at the optimum are many under a lag range (``tau_fast_ratio`` < 1,
        larger candidate radii) and would otherwise join the fleet into large components.
        """
        margin = self.backend.margin
        held = held_rows(table.gaps(clipped), table.coef0, table.coef1, margin, HELD_FRACTION * self.gains.sigma)
        n_controlled = np.count_nonzero(controlled)
        velocity, status = self._solve_rows(nominal, table, ~held, controlled, clipped)
        for _ in range(GENERATION_ROUNDS):
            if np.count_nonzero(status == STATUS_OK) != n_controlled:
                break
            again, changed = grown_rows(table.end0, table.end1, held, table.gaps(velocity), margin, controlled.size)
            if not changed.any():
                return velocity, status
            again_velocity, again_status = self._solve_rows(nominal, table, again, controlled, clipped)
            velocity[changed], status[changed] = again_velocity[changed], again_status[changed]
        return self._solve_rows(nominal, table, np.ones(table.lb.size, dtype=bool), controlled, clipped)

    def _solve_rows(self, nominal: np.ndarray, table: RowTable, on: np.ndarray, controlled: np.ndarray,
                    clipped: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Commands and statuses of the split QP of the table's rows ``on`` (mask)."""
        velocity = clipped.copy()
        status = np.where(controlled, np.int8(STATUS_OK), np.int8(STATUS_IDLE))
        blocks = split(table, on, velocity, nominal, self.backend.margin, self.gains.sigma)
        if blocks.members.size:
            self._solve_blocks(nominal, blocks, velocity, status)
        return velocity, status

    def _pair_rows(self, snap: Snapshot, radius: np.ndarray) -> PairRows:
        """The one QP's rows of every pair; for the pruned path, only the rows that can bind (``kept_pairs``)."""
        if self._one_qp_fleet:
            return pair_rows(self.gains, snap.position, snap.velocity, radius, snap.controlled, self._all_i,
                             self._all_j)
        return kept_pair_rows(self.gains, snap.position, snap.velocity, radius, snap.controlled)

    def _solve_blocks(self, nominal: np.ndarray, blocks: Blocks, velocity: np.ndarray, status: np.ndarray) -> None:
        """The blocks solved by the backend, every answer checked at once, the fallback where a check fails."""
        target = nominal.take(blocks.members, axis=0).ravel()
        box, sigma = self._box, self.gains.sigma
        x, solved = self.backend.solve_blocks(target, blocks.entries, blocks.entry_at, blocks.lb + self.backend.margin,
                                              box.inner_upper[:target.size], blocks.x_at, blocks.row_at)
        solved &= block_answers(x, blocks.entries, blocks.entry_at, blocks.x_at, blocks.row_at, blocks.lb, sigma,
                                BOX_TOLERANCE, ROW_TOLERANCE)
        velocity[blocks.members] = x.reshape(-1, 3)
        for k in np.flatnonzero(~solved).tolist():
            members = blocks.members[blocks.x_at[k] // 3:blocks.x_at[k + 1] // 3]
            fallback, code, _ = self._fallback(nominal[members].ravel(), blocks.matrix(k),
                                               blocks.lb[blocks.row_at[k]:blocks.row_at[k + 1]], box,
                                               int(blocks.n_landing[k]))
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

    def _check(self, velocity: np.ndarray, status: np.ndarray, table: RowTable) -> tuple[float, int]:
        """Verify the commands of every UAV reported ``ok`` on the table's rows; brake any that fail.

        Returns the largest row or box violation among ``ok`` UAVs (after braking the failures)
        and the number of kept rows active at the solution.
        """
        worst, active = check_rows(table.end0, table.end1, table.gaps(velocity), velocity, status, STATUS_OK,
                                   STATUS_IDLE, STATUS_BRAKING, ROW_TOLERANCE, ACTIVE_TOLERANCE)
        box = float(max(0.0, np.abs(velocity).max() - self.gains.sigma)) if velocity.size else 0.0
        return max(worst, box), int(active)

    def _braking_everyone(self, snap: Snapshot) -> Command:
        n = snap.n_uavs
        status = np.where(snap.controlled, STATUS_BRAKING, STATUS_IDLE).astype(np.int8)
        zeros = np.zeros((n, 3))
        return Command(velocity=zeros, nominal=zeros.copy(), status=status, h_landing=np.zeros(n),
                       in_touchdown_zone=np.zeros(n, dtype=bool))


def _crossing_pair(n: int) -> Snapshot:
    """``n`` UAVs 20 m apart, of which the first two, 0.8 m apart, head for each other's side: a tick with a
    closed-form row and a QP block, to run every kernel of the pruned path once (world ENU, m)."""
    position = np.stack((20.0 * np.arange(n), np.zeros(n), np.full(n, 2.0)), axis=1)
    position[1, 0] = 0.8
    pad = position * [1.0, 1.0, 0.0] + [0.0, 0.0, 0.1]
    pad[:2, 0] = [5.0, -4.2]
    return Snapshot.landing_fleet(0.0, position, np.zeros((n, 3)), pad, np.zeros((n, 3)), np.full(n, 0.25))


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


def _rows_hold(gaps: np.ndarray) -> bool:
    """True when every row gap ``A x - lb`` is at least ``-1e-6``."""
    return gaps.size == 0 or bool(np.minimum.reduce(gaps) >= -ROW_TOLERANCE)


def _worst_violation(gaps: np.ndarray) -> float:
    """``max(0, -min(gaps))``: how far the worst row is violated (0 when all hold or there are none)."""
    return float(max(0.0, -np.minimum.reduce(gaps))) if gaps.size else 0.0


def _active(gaps: np.ndarray) -> int:
    """How many rows hold with equality (a gap within ``ACTIVE_TOLERANCE`` of zero)."""
    return int(np.count_nonzero(np.abs(gaps) < ACTIVE_TOLERANCE))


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
