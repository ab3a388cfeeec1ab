"""The control law of a robot, eqs. (2) and (10)-(12), for a batch of robots (one or all).

A robot sees only its own local state: its sensed position and velocity, its density (the
integrated one under the continuity form, A1), the latest beacon it heard from each
neighbour, and the field direction E/|E| it got for its sensed position. From these it
computes its control u and the beacon it broadcasts. Nothing here reads an identity: the
neighbour columns only carry an order (ascending sender slot), which fixes the order of
the neighbour sums so that a batch of one and a batch of all give the same bits.

Units: metres, seconds; u in m/s^2. Frame: the scenario's world frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from agent import sph

if TYPE_CHECKING:
    from common.scenario import Scenario

BEACON_WIDTH = 6
"""Columns of a beacon row: x, y, vx, vy, rho, P."""
PADDING_BEACON = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.0])
"""What fills unused neighbour columns: at rest, unit density (no division by zero)."""


@dataclass(frozen=True)
class ControllerParams:
    """Everything the law needs besides the robot's state: SPH constants and gains (A6)."""

    sph: sph.SphParams
    k: float
    c1: float
    c2: float
    dt: float

    @classmethod
    def from_scenario(cls, scn: Scenario) -> ControllerParams:
        c = scn.control
        return cls(sph.SphParams.from_scenario(scn), c.k, c.c1, c.c2, scn.time.dt)


@dataclass(frozen=True)
class RobotState:
    """Local state of n robots: sensed x (n, 2) m, v (n, 2) m/s, density rho (n,) kg/m^2.

    rho is the robot's memory of its density; only the continuity form (A1) reads it.
    """

    x: np.ndarray
    v: np.ndarray
    rho: np.ndarray


@dataclass(frozen=True)
class Neighbours:
    """The beacons n robots hold, padded to K per robot: column k of robot i is its k-th
    neighbour, in ascending sender slot.

    beacons (BEACON_WIDTH, K, n): field f of robot i's k-th beacon is beacons[f, k, i];
    valid (K, n) marks real entries (padding never reaches a sum); age (K, n) is how many
    ticks ago each beacon was sent. Neighbour-major so that one neighbour column of all
    robots is contiguous, which the sequential neighbour sums walk through. Padding must
    hold a finite beacon with rho > 0 (e.g. `PADDING_BEACON`) so that the unused lanes
    compute harmlessly.
    """

    beacons: np.ndarray
    valid: np.ndarray
    age: np.ndarray

    @classmethod
    def empty(cls, n: int) -> Neighbours:
        return cls(
            np.zeros((BEACON_WIDTH, 0, n)), np.zeros((0, n), bool), np.zeros((0, n), np.int64)
        )

    def robot(self, i: int) -> Neighbours:
        """Robot i's own view as a batch of one, padding dropped."""
        k = int(self.valid[:, i].sum())
        sl = slice(i, i + 1)
        return Neighbours(self.beacons[:, :k, sl], self.valid[:k, sl], self.age[:k, sl])


@dataclass(frozen=True)
class ControlOutput:
    """u (n, 2) m/s^2; beacon (n, BEACON_WIDTH) to broadcast; rho (n,) the density memory
    for the next tick (the summation density of this tick, or rho + dt drho/dt)."""

    u: np.ndarray
    beacon: np.ndarray
    rho: np.ndarray


def control(
    params: ControllerParams, state: RobotState, nbrs: Neighbours, direction: np.ndarray
) -> ControlOutput:
    """Eqs. (2), (10)-(12) for every row; `direction` (n, 2) is E/|E| at state.x (0 where
    the field gives no direction, e.g. inside the band)."""
    p = params.sph
    xb, yb, vxb, vyb, rho_b, p_b = nbrs.beacons  # each (K, n)
    x, y, vx, vy = state.x[:, 0], state.x[:, 1], state.v[:, 0], state.v[:, 1]
    dx = x - xb
    dy = y - yb
    r2 = dx * dx + dy * dy
    m = p.mass

    w, f = sph.kernel_and_gradient(np.sqrt(r2), p.h)
    if p.summation_density:
        # rho_a = sum_b m_b W_ab with the self term first (A1 default).
        self_term = np.full(len(x), m * sph.kernel_at_zero(p.h))
        rho = sph.neighbour_sum(m * w, nbrs.valid, self_term)
    else:
        rho = state.rho
    pr = sph.pressure(rho, p)

    vdotx = (vx - vxb) * dx + (vy - vyb) * dy
    cbar = 0.5 * (sph.sound_speed(rho, p) + sph.sound_speed(rho_b, p))
    rhobar = 0.5 * (rho + rho_b)
    pi = sph.viscosity(vdotx, r2, cbar, rhobar, p)
    # (11): a_a = - sum_b m (P_a/rho_a^2 + P_b/rho_b^2 + Pi_ab) F(r_ab) x_ab
    coef = m * ((pr / (rho * rho) + p_b / (rho_b * rho_b) + pi) * f)
    terms = [coef * dx, coef * dy]
    if not p.summation_density:
        terms.append(m * (vdotx * f))  # (2) continuity: drho_a/dt = sum_b m v_ab . grad_a W_ab
    start = np.zeros((len(terms), len(x)))
    sums = sph.neighbour_sum(np.stack(terms, axis=1), nbrs.valid, start)

    a_sph = -sums[:2].T
    # (10) u = k a_SPH + f, (12) f = c1 E/|E| - c2 v
    u = params.k * a_sph + (params.c1 * direction - params.c2 * state.v)
    rho_next = rho if p.summation_density else rho + params.dt * sums[2]
    beacon = np.column_stack([state.x, state.v, rho, pr])
    return ControlOutput(u=u, beacon=beacon, rho=rho_next)
