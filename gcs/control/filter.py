"""The safety filter: the centralized CBF-QP of the paper, pruned and split exactly.

``SafetyFilter.step(snapshot) -> Command`` computes, for every controlled UAV, the velocity
setpoint closest to the nominal command that satisfies every landing and collision row and
the box ``|u_k| <= sigma`` (paper ``eq:cbf_form``; rows in :mod:`gcs.control.rows`).

How a tick is solved (``pruning: true``, the default):

1. Rows that cannot bind anywhere in the box are left out (exact, see ``rows``); candidate
   pairs come from all pairs for small fleets and from a k-d tree query with the radius of
   :func:`~gcs.control.rows.candidate_radius` for large ones.
2. UAVs that share no kept row are independent: the QP splits into the connected components
   of the kept pair rows, each solved alone. A UAV with no row gets its nominal command
   clipped to the box; a UAV with one row gets the exact closed form
   (:func:`~gcs.control.solvers.project_halfspace_box`); larger components go to the backend.

Fleets of at most ``ONE_QP_UP_TO`` UAVs, and every fleet with ``pruning: false`` (the paper's
formulation), are solved as one QP with a fixed shape (3N variables, N landing rows, every
pair row): rows that are dropped or cannot bind get no lower bound, UAVs that are not
controlled get the bounds ``[0, 0]`` and zero coefficients. For three UAVs the split costs more
than it saves; the answer is the same.

Every command is checked before it is returned: each kept row holds to 1e-6 and the box to
1e-9. When a component's QP fails or its answer fails the check, the fallback is:

- ``landing_relaxed``: the landing rows get a slack with weight 1e6 (collision rows and the
  box stay hard);
- ``braking``: failing that too, the component's UAVs are commanded to stop (zero velocity).

The status of each UAV is reported per tick; nothing non-finite is ever returned.
"""
from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from gcs.config import Config, ControlConfig
from gcs.control.nominal import apply_touchdown_descent, nominal_command, touchdown_zone
from gcs.control.rows import LandingRows, LawGains, PairRows, candidate_radius, landing_rows, pair_rows, rows_that_can_bind
from gcs.control.snapshot import (STATUS_BRAKING, STATUS_IDLE, STATUS_LANDING_RELAXED, STATUS_OK, Command,
                                  Snapshot)
from gcs.control.solvers import QpBackend, make_backend, project_halfspace_box

ROW_TOLERANCE = 1e-6
BOX_TOLERANCE = 1e-9
SLACK_WEIGHT = 1e6
ALL_PAIRS_UP_TO = 40
ONE_QP_UP_TO = 8
_NO_BOUND = -1e30


class SafetyFilter:
    """The CBF-QP safety filter for a fleet of ``n_uavs`` (pure: no clock, no I/O)."""

    def __init__(self, control: ControlConfig, tau: np.ndarray, backend: QpBackend | None = None,
                 pruning: bool | None = None):
        barrier = control.barrier
        self.control = control
        self.gains = LawGains(order=barrier.order, alpha=barrier.alpha, beta=barrier.beta, rho_l=barrier.rho_l,
                              rho_s=barrier.rho_s, k1=barrier.k1, k2=barrier.k2, sigma=control.sigma_mps,
                              tau=per_axis_tau(tau))
        self.n_uavs = int(self.gains.tau.shape[0])
        self.backend = backend if backend is not None else make_backend(control.solver)
        self.pruning = control.pruning if pruning is None else pruning
        self._all_i, self._all_j = np.triu_indices(self.n_uavs, k=1)
        self._one_qp = _OneQpLayout(self.n_uavs, self._all_i, self._all_j)

    @classmethod
    def from_config(cls, config: Config, **overrides) -> "SafetyFilter":
        """The filter for a whole config (``tau`` per UAV from the config)."""
        return cls(config.control, uav_tau(config), **overrides)

    # ------------------------------------------------------------------ the tick
    def step(self, snap: Snapshot) -> Command:
        """The safe velocity setpoints for ``snap`` (world ENU, m/s)."""
        solve_before = self.backend.solve_time_s
        sigma = self.gains.sigma
        touchdown = self.control.touchdown
        n = snap.n_uavs
        if not snap.is_finite():
            return self._braking_everyone(snap)

        nominal = nominal_command(self.control.kp, snap.position, snap.target_position, snap.target_velocity)
        landing = landing_rows(self.gains, snap.position, snap.velocity, snap.pad_position, snap.pad_velocity,
                               snap.pad_acceleration)
        zone = touchdown_zone(touchdown, snap.position - snap.pad_position, landing.axis_distance,
                              snap.velocity - snap.pad_velocity, snap.touchdown)
        nominal = apply_touchdown_descent(nominal, zone, snap.pad_velocity, touchdown.descent_speed_mps)
        controlled = snap.controlled
        landing_on = controlled & snap.landing & ~zone & (landing.axis_distance >= self.control.barrier.axis_epsilon_m)
        radius = snap.radius + self.control.barrier.radius_margin_m
        pairs = pair_rows(self.gains, snap.position, snap.velocity, radius, controlled, *self._candidates(snap, radius))

        one_qp = not self.pruning or n <= ONE_QP_UP_TO
        if one_qp:
            pair_on = controlled[pairs.i] | controlled[pairs.j]
        else:
            landing_on &= rows_that_can_bind(landing.lb, sigma, landing.a)
            pair_on = rows_that_can_bind(pairs.lb, sigma, pairs.ci, pairs.cj) & (controlled[pairs.i] | controlled[pairs.j])

        velocity = np.zeros((n, 3))
        status = np.full(n, STATUS_IDLE, dtype=np.int8)
        if one_qp:
            violation, active = self._solve_one_qp(nominal, landing, landing_on, pairs, pair_on, controlled,
                                                   velocity, status)
        else:
            velocity[controlled] = np.clip(nominal[controlled], -sigma, sigma)
            status[controlled] = STATUS_OK
            self._solve_split(nominal, landing, landing_on, pairs, pair_on, controlled, velocity, status)
            np.clip(velocity, -sigma, sigma, out=velocity)
            violation, active = self._check(velocity, status, landing, landing_on, pairs, pair_on)
        kept = np.flatnonzero(pair_on)
        return Command(
            velocity=velocity, nominal=nominal, status=status, h_landing=landing.h, in_touchdown_zone=zone,
            pairs=np.stack((pairs.i[kept], pairs.j[kept]), axis=1), h_pairs=pairs.h[kept], active_rows=active,
            max_violation=violation, solve_time_s=self.backend.solve_time_s - solve_before,
        )

    def _solve_one_qp(self, nominal: np.ndarray, landing: LandingRows, landing_on: np.ndarray, pairs: PairRows,
                      pair_on: np.ndarray, controlled: np.ndarray, velocity: np.ndarray,
                      status: np.ndarray) -> tuple[float, int]:
        """Every UAV and row in one fixed-shape QP; returns (max violation, active rows)."""
        if not controlled.any():
            return 0.0, 0
        n = controlled.shape[0]
        A, lb = self._one_qp.assemble(landing.a, np.where(landing_on, landing.lb, _NO_BOUND), pairs.ci, pairs.cj,
                                      np.where(pair_on, pairs.lb, _NO_BOUND))
        bound = np.repeat(np.where(controlled, self.gains.sigma, 0.0), 3)
        target = np.where(controlled[:, None], nominal, 0.0).ravel()
        x, code = self._solve_with_fallback(target, A, lb, bound, n)
        velocity[:] = x.reshape(n, 3)
        status[controlled] = code
        gaps = A @ x - lb
        held = gaps[lb > _NO_BOUND]
        violation = float(max(0.0, -held.min())) if held.size and code == STATUS_OK else 0.0
        return violation, int(np.count_nonzero(np.abs(held) < 1e-7))

    # ------------------------------------------------------------------ pieces
    def _candidates(self, snap: Snapshot, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pairs that might bind: all pairs for small fleets, a k-d tree query otherwise."""
        if not self.pruning or self.n_uavs <= ALL_PAIRS_UP_TO:
            return self._all_i, self._all_j
        speed = float(np.sqrt(np.max(np.einsum("ij,ij->i", snap.velocity, snap.velocity)))) if self.n_uavs else 0.0
        reach = candidate_radius(self.gains, float(np.max(radius)), max(speed, self.gains.sigma))
        found = cKDTree(snap.position).query_pairs(reach, output_type="ndarray")
        if found.shape[0] == 0:
            return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
        return found[:, 0], found[:, 1]

    def _solve_split(self, nominal: np.ndarray, landing: LandingRows, landing_on: np.ndarray, pairs: PairRows,
                     pair_on: np.ndarray, controlled: np.ndarray, velocity: np.ndarray, status: np.ndarray) -> None:
        """Solve the connected components of the kept rows independently (exactly equivalent)."""
        n = controlled.shape[0]
        kept = np.flatnonzero(pair_on)
        both = kept[controlled[pairs.i[kept]] & controlled[pairs.j[kept]]]
        label = connected_labels(n, pairs.i[both], pairs.j[both])
        rows_per_uav = landing_on.astype(int)
        ends = np.concatenate((pairs.i[kept], pairs.j[kept]))
        ends = ends[controlled[ends]]
        np.add.at(rows_per_uav, ends, 1)
        size = np.bincount(label, minlength=n)
        alone = controlled & (size[label] == 1)

        single = np.flatnonzero(alone & (rows_per_uav == 1))
        if single.size:
            a, lb = self._single_rows(single, landing, landing_on, pairs, kept)
            u, feasible = project_halfspace_box(nominal[single], a, lb, self.gains.sigma)
            velocity[single[feasible]] = u[feasible]
            alone[single[~feasible]] = False  # infeasible: solved below, with the fallback
            rows_per_uav[single[~feasible]] = 2

        busy = controlled & (rows_per_uav > 0) & ~(alone & (rows_per_uav <= 1))
        if not busy.any():
            return
        for component in np.unique(label[busy]):
            members = np.flatnonzero(label == component)
            self._solve_component(members, nominal, landing, landing_on, pairs, pair_on, velocity, status)

    @staticmethod
    def _single_rows(single: np.ndarray, landing: LandingRows, landing_on: np.ndarray, pairs: PairRows,
                     kept: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The one row of each UAV in ``single``: its landing row or its one obstacle row."""
        a = landing.a[single].copy()
        lb = landing.lb[single].copy()
        pair_single = ~landing_on[single]
        if pair_single.any():
            where = np.full(landing.a.shape[0], -1)
            where[single] = np.arange(single.size)
            for ends, coeff in ((pairs.i, pairs.ci), (pairs.j, pairs.cj)):
                slot = where[ends[kept]]
                hit = (slot >= 0) & np.isin(ends[kept], single[pair_single]) & np.any(coeff[kept] != 0.0, axis=1)
                a[slot[hit]] = coeff[kept[hit]]
                lb[slot[hit]] = pairs.lb[kept[hit]]
        return a, lb

    def _solve_component(self, members: np.ndarray, nominal: np.ndarray, landing: LandingRows,
                         landing_on: np.ndarray, pairs: PairRows, pair_on: np.ndarray, velocity: np.ndarray,
                         status: np.ndarray) -> None:
        """One QP over the UAVs of one component; writes their commands and status."""
        A, lb, n_landing = component_matrix(members, landing, landing_on, pairs, pair_on)
        bound = np.full(3 * members.size, self.gains.sigma)
        x, code = self._solve_with_fallback(nominal[members].ravel(), A, lb, bound, n_landing)
        velocity[members] = x.reshape(members.size, 3)
        status[members] = code

    def _solve_with_fallback(self, target: np.ndarray, A: np.ndarray, lb: np.ndarray, bound: np.ndarray,
                             n_landing: int) -> tuple[np.ndarray, int]:
        """``argmin ||x - target||^2 s.t. A x >= lb, |x| <= bound``, checked, with the fallback chain.

        The first ``n_landing`` rows of ``A`` are landing rows (relaxed first). Returns the command
        (clipped to the box) and its status code.
        """
        sigma = self.gains.sigma
        size = target.size
        inner = bound * (1.0 - 1e-12)
        weights = np.ones(size)
        x, solved = self.backend.solve(target, weights, A, lb + self.backend.margin, -inner, inner)
        if solved and _holds(x, A, lb, sigma):
            return np.clip(x, -bound, bound), STATUS_OK
        if n_landing:
            slack = np.zeros((A.shape[0], n_landing))
            slack[np.arange(n_landing), np.arange(n_landing)] = 1.0
            x, solved = self.backend.solve(
                np.concatenate((target, np.zeros(n_landing))), np.concatenate((weights, np.full(n_landing, SLACK_WEIGHT))),
                np.hstack((A, slack)), lb + self.backend.margin, np.concatenate((-inner, np.zeros(n_landing))),
                np.concatenate((inner, np.full(n_landing, 1e6))))
            if solved and _holds(x[:size], A[n_landing:], lb[n_landing:], sigma):
                return np.clip(x[:size], -bound, bound), STATUS_LANDING_RELAXED
        return np.zeros(size), STATUS_BRAKING

    def _check(self, velocity: np.ndarray, status: np.ndarray, landing: LandingRows, landing_on: np.ndarray,
               pairs: PairRows, pair_on: np.ndarray) -> tuple[float, int]:
        """Verify the commands of every UAV reported ``ok``; brake any that fail.

        Returns the largest row or box violation among ``ok`` UAVs (after braking the failures)
        and the number of rows active at the solution.
        """
        ok = status == STATUS_OK
        landing_gap = np.einsum("ij,ij->i", landing.a, velocity) - landing.lb
        pair_gap = (np.einsum("ij,ij->i", pairs.ci, velocity[pairs.i])
                    + np.einsum("ij,ij->i", pairs.cj, velocity[pairs.j]) - pairs.lb)
        landing_checked = landing_on & ok
        pair_checked = pair_on & (ok[pairs.i] | ~self._controlled_mask(status)[pairs.i]) & (
            ok[pairs.j] | ~self._controlled_mask(status)[pairs.j])
        failed = np.zeros(status.shape[0], dtype=bool)
        failed[landing_checked & (landing_gap < -ROW_TOLERANCE)] = True
        bad_pairs = pair_checked & (pair_gap < -ROW_TOLERANCE)
        failed[pairs.i[bad_pairs]] = True
        failed[pairs.j[bad_pairs]] = True
        failed &= ok
        worst = 0.0
        if failed.any():
            velocity[failed] = 0.0
            status[failed] = STATUS_BRAKING
        else:
            gaps = np.concatenate((landing_gap[landing_checked], pair_gap[pair_checked]))
            worst = float(max(0.0, -gaps.min())) if gaps.size else 0.0
        box = float(max(0.0, np.abs(velocity).max() - self.gains.sigma)) if velocity.size else 0.0
        active = int(np.count_nonzero(np.abs(landing_gap[landing_on]) < 1e-7)
                     + np.count_nonzero(np.abs(pair_gap[pair_on]) < 1e-7))
        return max(worst, box), active

    @staticmethod
    def _controlled_mask(status: np.ndarray) -> np.ndarray:
        return status != STATUS_IDLE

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


def _holds(x: np.ndarray, A: np.ndarray, lb: np.ndarray, sigma: float) -> bool:
    """True when ``x`` is finite, in the box to 1e-9 and every row of ``A x >= lb`` holds to 1e-6."""
    if not np.isfinite(x).all() or np.abs(x).max(initial=0.0) > sigma + BOX_TOLERANCE:
        return False
    return bool(A.shape[0] == 0 or np.min(A @ x - lb) >= -ROW_TOLERANCE)


def component_matrix(members: np.ndarray, landing: LandingRows, landing_on: np.ndarray, pairs: PairRows,
                     pair_on: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Dense rows ``A x >= lb`` of one component; landing rows first. Returns ``(A, lb, n_landing)``."""
    n = landing.a.shape[0]
    local = np.full(n, -1)
    local[members] = np.arange(members.size)
    l_rows = members[landing_on[members]]
    p_rows = np.flatnonzero(((local[pairs.i] >= 0) | (local[pairs.j] >= 0)) & pair_on)
    n_landing, m = l_rows.size, l_rows.size + p_rows.size
    A = np.zeros((m, 3 * members.size))
    lb = np.empty(m)
    span = np.arange(3)
    if n_landing:
        A[np.arange(n_landing)[:, None], 3 * local[l_rows][:, None] + span] = landing.a[l_rows]
        lb[:n_landing] = landing.lb[l_rows]
    if p_rows.size:
        rows = n_landing + np.arange(p_rows.size)
        for ends, coeff in ((pairs.i, pairs.ci), (pairs.j, pairs.cj)):
            slot = local[ends[p_rows]]
            has = slot >= 0
            A[rows[has][:, None], 3 * slot[has][:, None] + span] = coeff[p_rows[has]]
        lb[n_landing:] = pairs.lb[p_rows]
    return A, lb, n_landing


class _OneQpLayout:
    """Where each coefficient of the fixed-shape QP goes: N landing rows, then every pair row."""

    def __init__(self, n: int, i: np.ndarray, j: np.ndarray):
        cols = 3 * n
        span = np.arange(3)
        self.shape = (n + i.size, cols)
        self.landing_at = ((np.arange(n) * cols)[:, None] + 3 * np.arange(n)[:, None] + span).ravel()
        pair_rows_at = ((n + np.arange(i.size)) * cols)[:, None]
        self.pair_i_at = (pair_rows_at + 3 * i[:, None] + span).ravel()
        self.pair_j_at = (pair_rows_at + 3 * j[:, None] + span).ravel()

    def assemble(self, a: np.ndarray, landing_lb: np.ndarray, ci: np.ndarray, cj: np.ndarray,
                 pair_lb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        A = np.zeros(self.shape)
        flat = A.reshape(-1)
        flat[self.landing_at] = a.ravel()
        flat[self.pair_i_at] = ci.ravel()
        flat[self.pair_j_at] = cj.ravel()
        return A, np.concatenate((landing_lb, pair_lb))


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
