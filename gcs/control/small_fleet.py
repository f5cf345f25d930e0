"""The one QP of a small fleet, built in plain float arithmetic.

For a few UAVs a tick is dominated by numpy's cost per call (about a microsecond on arrays of
three numbers), and building the rows with numpy takes some forty calls. :class:`ScalarLaw`
computes the same quantities as :mod:`gcs.control.rows` and :mod:`gcs.control.nominal` (same
formulas, see there) UAV by UAV and pair by pair on Python floats, straight into the layout of
the filter's fixed-shape QP: N landing rows, then one row per pair ``i < j`` in
``numpy.triu_indices`` order. World ENU frame, SI units. The filter uses it up to
``SCALAR_UP_TO`` UAVs, where it is faster than the vectorized path; tests hold the two equal.
"""
from __future__ import annotations

import math
from itertools import chain
from typing import NamedTuple

import numpy as np

from gcs.config import ControlConfig
from gcs.control.barriers import AXIS_DISTANCE_FLOOR
from gcs.control.rows import LawGains
from gcs.control.snapshot import Snapshot

Vec3 = tuple[float, float, float]
_ZERO: Vec3 = (0.0, 0.0, 0.0)


class ScalarTick(NamedTuple):
    """One tick's QP data as flat lists (UAV ``k``'s 3 numbers at ``3k:3k+3``).

    ``coefficients``: every UAV's landing coefficients (3N), then each pair's ``c_i`` (3P), then each
    pair's ``c_j`` (3P). ``lb``: N landing bounds then P pair bounds, ``no_bound`` where a row is
    off. ``held``: which rows are on. ``target``: the nominal command where the UAV is controlled,
    zero for an obstacle.
    """

    nominal: list[float]
    target: list[float]
    coefficients: list[float]
    lb: list[float]
    held: list[bool]
    h_landing: list[float]
    zone: list[bool]
    h_pairs: list[float]


_LandingRow = tuple[float, float, Vec3, float]  # h (m), axis distance (m), coefficients a, lb
_PairRow = tuple[float, Vec3, Vec3, float]  # h (m^2), coefficients c_i and c_j, lb


class ScalarLaw:
    """:func:`~gcs.control.rows.landing_rows`, :func:`~gcs.control.rows.pair_rows`, the touchdown zone
    and the nominal command of a small fleet, on floats (see the module docstring)."""

    def __init__(self, control: ControlConfig, gains: LawGains, no_bound: float):
        barrier, touchdown = control.barrier, control.touchdown
        self._order, self._alpha, self._rho_l, self._rho_s = gains.order, gains.alpha, gains.rho_l, gains.rho_s
        self._tau_fast_ratio = gains.tau_fast_ratio
        self._kp = control.kp
        self._axis_epsilon = barrier.axis_epsilon_m
        self._radius_margin = barrier.radius_margin_m
        self._touchdown = touchdown
        self._descent = touchdown.descent_speed_mps
        self._no_bound = no_bound
        self._ab = gains.alpha * gains.beta
        self._k_sum, self._k_product = gains.k1 + gains.k2, gains.k1 * gains.k2
        self._inv_tau: list[Vec3] = [tuple(row) for row in gains.inv_tau.tolist()]
        n = len(self._inv_tau)
        self._pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]

    def tick(self, snap: Snapshot) -> ScalarTick | None:
        """The QP data of ``snap``, or None when some number in it is not finite."""
        p, v = snap.position.tolist(), snap.velocity.tolist()
        pad_p, pad_v, pad_a = snap.pad_position.tolist(), snap.pad_velocity.tolist(), snap.pad_acceleration.tolist()
        target_p, target_v = snap.target_position.tolist(), snap.target_velocity.tolist()
        radius = snap.radius.tolist()
        if not math.isfinite(snap.t + sum(chain.from_iterable(p + v + pad_p + pad_v + pad_a + target_p + target_v))
                             + sum(radius)):
            return None  # a finite sum has finite terms; a non-finite one is left to the exact test
        controlled, landing, was_in_zone = snap.controlled.tolist(), snap.landing.tolist(), snap.touchdown.tolist()
        tick = ScalarTick(nominal=[], target=[], coefficients=[], lb=[], held=[], h_landing=[], zone=[], h_pairs=[])
        for k, (pk, vk, pdk, vdk) in enumerate(zip(p, v, pad_p, pad_v)):
            e = (pk[0] - pdk[0], pk[1] - pdk[1], pk[2] - pdk[2])
            w = (vk[0] - vdk[0], vk[1] - vdk[1], vk[2] - vdk[2])
            h, axis_distance, a, row_lb = self._landing_row(e, w, vk, vdk, pad_a[k], self._inv_tau[k])
            in_zone = self._in_touchdown_zone(axis_distance, e[2], w, was_in_zone[k])
            u = self._nominal(pk, target_p[k], target_v[k], vdk[2] if in_zone else None)
            on = axis_distance >= self._axis_epsilon and controlled[k] and landing[k] and not in_zone
            tick.nominal.extend(u)
            tick.target.extend(u if controlled[k] else _ZERO)
            tick.coefficients.extend(a)
            tick.lb.append(row_lb if on else self._no_bound)
            tick.held.append(on)
            tick.h_landing.append(h)
            tick.zone.append(in_zone)
        self._add_pair_rows(tick, p, v, radius, controlled)
        return tick

    def _add_pair_rows(self, tick: ScalarTick, p: list[list[float]], v: list[list[float]], radius: list[float],
                       controlled: list[bool]) -> None:
        """Append every pair's row to ``tick`` (its ``c_i`` after all landing rows, its ``c_j`` after all ``c_i``)."""
        if self._radius_margin:
            radius = [r + self._radius_margin for r in radius]
        rows = [self._pair_row(p[i], p[j], v[i], v[j], radius[i] + radius[j], controlled[i], controlled[j],
                               self._inv_tau[i], self._inv_tau[j]) for i, j in self._pairs]
        for (h, ci, _, row_lb), (i, j) in zip(rows, self._pairs):
            on = controlled[i] or controlled[j]
            tick.coefficients.extend(ci)
            tick.lb.append(row_lb if on else self._no_bound)
            tick.held.append(on)
            tick.h_pairs.append(h)
        for _, _, cj, _ in rows:
            tick.coefficients.extend(cj)

    def _landing_row(self, e: Vec3, w: Vec3, v: Vec3, pad_v: Vec3, pad_a: list[float],
                     inv_tau: Vec3) -> _LandingRow:
        """One UAV's landing row from ``e = p - p_d`` (m) and ``w = v - p_d'`` (m/s)."""
        alpha, (ex, ey, ez), (wx, wy, wz) = self._alpha, e, w
        d = math.hypot(ex, ey)
        scaled_decay = self._ab * math.exp(-alpha * d)
        c = (alpha * d - 1.0) * scaled_decay / max(d, AXIS_DISTANCE_FLOOR)
        h = ez - d * scaled_decay
        gx, gy = c * ex, c * ey
        if self._order == 1:
            return h, d, (gx, gy, 1.0), gx * pad_v[0] + gy * pad_v[1] + pad_v[2] - self._rho_l * h
        a = (gx * inv_tau[0], gy * inv_tau[1], inv_tau[2])
        along = (ex * wx + ey * wy) / d if d > AXIS_DISTANCE_FLOOR else wx
        radial = alpha * (2.0 - alpha * d) * scaled_decay
        curvature = (radial - c) * along * along + c * (wx * wx + wy * wy)
        k_sum = self._k_sum
        rest = (curvature + self._k_product * h + gx * (k_sum * wx - pad_a[0]) + gy * (k_sum * wy - pad_a[1])
                + (k_sum * wz - pad_a[2]))
        return h, d, a, self._lag_robust_bound(a[0] * v[0] + a[1] * v[1] + a[2] * v[2], rest)

    def _pair_row(self, p_i: list[float], p_j: list[float], v_i: list[float], v_j: list[float], reach: float,
                  controlled_i: bool, controlled_j: bool, inv_tau_i: Vec3, inv_tau_j: Vec3) -> _PairRow:
        """The collision row of one pair, ``reach = s_i + s_j`` (m)."""
        rx, ry, rz = p_i[0] - p_j[0], p_i[1] - p_j[1], p_i[2] - p_j[2]
        h = rx * rx + ry * ry + rz * rz - reach * reach
        fx, fy, fz = 2.0 * rx, 2.0 * ry, 2.0 * rz
        if self._order == 1:
            lb = -self._rho_s * h
            if not controlled_i:  # an obstacle keeps its velocity: known in h_s'
                lb -= fx * v_i[0] + fy * v_i[1] + fz * v_i[2]
            if not controlled_j:
                lb += fx * v_j[0] + fy * v_j[1] + fz * v_j[2]
            return h, (fx, fy, fz) if controlled_i else _ZERO, (-fx, -fy, -fz) if controlled_j else _ZERO, lb
        gi = inv_tau_i if controlled_i else _ZERO
        gj = inv_tau_j if controlled_j else _ZERO
        dx, dy, dz = v_i[0] - v_j[0], v_i[1] - v_j[1], v_i[2] - v_j[2]
        rest = 2.0 * (dx * dx + dy * dy + dz * dz) + self._k_product * h + self._k_sum * (fx * dx + fy * dy + fz * dz)
        known = (fx * (gi[0] * v_i[0] - gj[0] * v_j[0]) + fy * (gi[1] * v_i[1] - gj[1] * v_j[1])
                 + fz * (gi[2] * v_i[2] - gj[2] * v_j[2]))
        return (h, (fx * gi[0], fy * gi[1], fz * gi[2]), (-(fx * gj[0]), -(fy * gj[1]), -(fz * gj[2])),
                self._lag_robust_bound(known, rest))

    def _lag_robust_bound(self, known: float, rest: float) -> float:
        """:func:`~gcs.control.rows.lag_robust_bound` of one row."""
        return known - (self._tau_fast_ratio * rest if rest > 0.0 else rest)

    def _in_touchdown_zone(self, axis_distance: float, height: float, w: Vec3, was_in_zone: bool) -> bool:
        """:func:`~gcs.control.nominal.touchdown_zone` of one UAV (``height`` above the pad, m)."""
        zone = self._touchdown
        if (axis_distance < zone.radius_m and height < zone.height_m
                and w[0] * w[0] + w[1] * w[1] + w[2] * w[2] < zone.max_relative_speed_mps ** 2):
            return True
        return was_in_zone and axis_distance < zone.exit_radius_m and height < zone.exit_height_m

    def _nominal(self, p: list[float], target_p: list[float], target_v: list[float],
                 pad_vz_in_zone: float | None) -> Vec3:
        """:func:`~gcs.control.nominal.nominal_command`, its vertical part capped in the touchdown zone
        (``pad_vz_in_zone``: the pad's vertical speed there, m/s, None outside)."""
        kp = self._kp
        uz = kp * (target_p[2] - p[2]) + target_v[2]
        if pad_vz_in_zone is not None:
            uz = min(uz, pad_vz_in_zone - self._descent)
        return kp * (target_p[0] - p[0]) + target_v[0], kp * (target_p[1] - p[1]) + target_v[1], uz
