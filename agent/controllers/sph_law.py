"""The paper's control law for one robot in plain Python floats: what a robot process
computes (the `sph` controller, agent/controllers/sph.py).

Eqs. (2)-(13) of docs/model.md for one robot and its neighbours' beacons, with the
constants of the cubic spline kernel (3). agent/controllers/sph_batch.py computes the
same law for a batch of robots with numpy (the in-process engine); the operations here
are its, one by one and in their order, so that both give the same bits
(tests/test_sph_law.py). A robot process loads no numpy: at ~18 neighbours numpy's
per-call cost is most of a batch-of-one evaluation, and numpy alone is ~7 MB of memory
per process.

Units: metres, seconds, kg/m^2 (densities), kg/s^2 (2-D pressures), m/s^2 (u).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

from fluidswarm.agent.exact import half_power_one, int_power

BEACON = ("x", "y", "vx", "vy", "rho", "P")
"""The beacon's fields: the sender's sensed position (m) and velocity (m/s), its density
(kg/m^2) and pressure (kg/s^2)."""
BEACON_WIDTH = len(BEACON)
KERNEL_NORM_2D = 10.0 / (7.0 * math.pi)
"""s h^2 of the 2-D cubic spline (3): the kernel integrates to 1 over the plane."""
KERNEL_W_SCALE = 0.25 * KERNEL_NORM_2D
"""W = KERNEL_W_SCALE / h^2 w for sph_kernel.kernel_shape's w."""
KERNEL_F_SCALE = 0.75 * KERNEL_NORM_2D
"""F = KERNEL_F_SCALE / h^4 f for sph_kernel.kernel_shape's f."""
Q_FLOOR = 1e-300
"""Where the kernel's f divides by q, q is at least this (f is 0 at q = 0 anyway)."""
REPULSION_R2_FLOOR = 1e-6
"""(13) divides by r^2, at least this times r0^2: a body on top of the robot gives a
finite (and, with x_ab = 0, zero) term instead of a division by zero."""


class SphParams(NamedTuple):
    """The SPH constants, resolved (eqs. (2)-(8), choices A1-A3; docs/model.md). b is the
    Tait stiffness B = 200 rho0 g H / gamma (6), kg/s^2; c0 = sqrt(200 g H) (7), m/s."""

    h: float
    mass: float
    rho0: float
    gamma: int
    b: float
    c0: float
    alpha: float
    beta: float
    eta: float
    summation_density: bool  # A1
    per_robot_sound_speed: bool  # A2
    clip_negative_pressure: bool  # A3


class Repulsion(NamedTuple):
    """The boundary force (13) of sensed bodies: they repel closer than `distance` (m)
    with strength D (m^2/s^2)."""

    distance: float
    strength: float


class LawParams(NamedTuple):
    """Everything the control law needs besides the robot's state: SPH constants, the
    gains of (10)-(12) (A6), the control period dt (s), the step of the continuity
    form's density integration (A1), and the repulsion of sensed bodies (13): None when
    the robot senses none (`sensing.range` 0), and then (13) is not computed at all."""

    sph: SphParams
    k: float
    c1: float
    c2: float
    dt: float
    repulsion: Repulsion | None = None

    @classmethod
    def of(cls, p: Mapping[str, Any], period: float, senses: bool) -> LawParams:
        """From the `sph` controller's parameters (agent/controllers/sph.py), its control
        period (s) and whether it senses bodies."""
        depth = 200.0 * p["g"] * p["max_depth"]
        sph = SphParams(
            h=p["h"],
            mass=p["mass"],
            rho0=p["rho0"],
            gamma=p["gamma"],
            b=p["rho0"] * depth / p["gamma"],
            c0=math.sqrt(depth),
            alpha=p["alpha"],
            beta=p["beta"],
            eta=p["eta"],
            summation_density=p["density"] == "summation",
            per_robot_sound_speed=p["sound_speed"] == "per_robot",
            clip_negative_pressure=p["clip_negative_pressure"],
        )
        repulsion = None
        if senses:
            repulsion = Repulsion(p["repulsion_distance"] * p["h"], p["repulsion_strength"])
        return cls(sph, p["k"], p["c1"], p["c2"], period, repulsion)


def control_one(
    params: LawParams,
    own: tuple[float, float, float, float],
    rho_memory: float,
    beacons: list[tuple[float, ...]],
    direction: tuple[float, float],
    bodies: tuple[tuple[float, float], ...] = (),
) -> tuple[tuple[float, float], tuple[float, ...], float]:
    """`control` for one robot in plain Python floats: (u, beacon, rho_next).

    own: the sensed (x, y, vx, vy); rho_memory: its density memory (A1, continuity form);
    beacons: the rows (x, y, vx, vy, rho, P) it holds, in ascending sender slot; direction:
    E/|E| at its sensed position; bodies: the sensed positions of the bodies around it, in
    the order the world gives them (13; read only when params.repulsion is set). Every
    operation is the batch version's, in its order
    (tests/test_sph_law.py compares the bits on random neighbourhoods): a robot process
    computes its one robot without numpy's per-call cost, which at ~18 neighbours is most
    of a batch-of-one evaluation. numpy's maximum(a, b) / minimum(a, b) return b when a
    equals b, which matters only for signed zeros: `a if a > b else b` is the same.
    """
    p = params.sph
    h, m, rho0, gamma = p.h, p.mass, p.rho0, p.gamma
    x, y, vx, vy = own
    near = []
    w_sum = 4.0  # (2): the self term, w = 4 at q = 0 (A1)
    for bx, by, bvx, bvy, rho_b, p_b in beacons:
        dx, dy, dvx, dvy = x - bx, y - by, vx - bvx, vy - bvy
        r2 = dx * dx + dy * dy
        q = math.sqrt(r2) / h
        # (3), branch-free as sph.kernel_shape: t = max(2 - q, 0), s = max(1 - q, 0).
        t = 2.0 - q
        t = t if t > 0.0 else 0.0
        s = 1.0 - q
        s = s if s > 0.0 else 0.0
        tt, ss = t * t, s * s
        w_sum = w_sum + (tt * t - 4.0 * (ss * s))
        f = (4.0 * ss - tt) / (q if q > Q_FLOOR else Q_FLOOR)
        near.append((dx, dy, dvx * dx + dvy * dy, r2, f, rho_b, p_b))
    if p.summation_density:
        rho = (m * KERNEL_W_SCALE / (h * h)) * w_sum
    else:
        rho = rho_memory
    pr = p.b * (int_power(rho / rho0, gamma) - 1.0)  # (8)
    if p.clip_negative_pressure:
        pr = pr if pr > 0.0 else 0.0  # A3
    ratio_a = half_power_one(rho / rho0, gamma - 1) if p.per_robot_sound_speed else 1.0
    h_mu, eta2 = h, p.eta * p.eta
    beta2, alpha_c0 = 2.0 * p.beta, p.alpha * p.c0
    own_term = pr / (rho * rho)
    sx = sy = sr = 0.0
    for dx, dy, vdotx, r2, f, rho_b, p_b in near:
        ratio_b = half_power_one(rho_b / rho0, gamma - 1) if p.per_robot_sound_speed else 1.0
        mu = h_mu * (vdotx if vdotx < 0.0 else 0.0) / (r2 + eta2)  # (4)-(5)
        pi = mu * (beta2 * mu - alpha_c0 * (ratio_a + ratio_b)) / (rho + rho_b)
        coef = (own_term + p_b / (rho_b * rho_b) + pi) * f  # (11)
        sx = sx + coef * dx
        sy = sy + coef * dy
        sr = sr + vdotx * f  # (2), continuity form
    scale = m * KERNEL_F_SCALE / (h * h * h * h)
    gain = -params.k * scale
    # (10) u = k a_SPH + f, (12) f = c1 E/|E| - c2 v
    u = (
        gain * sx + (params.c1 * direction[0] - params.c2 * vx),
        gain * sy + (params.c1 * direction[1] - params.c2 * vy),
    )
    if params.repulsion is not None:
        r0, strength = params.repulsion
        rx, ry = repulsion_one(r0 * r0, x, y, bodies)
        u = (u[0] + strength * rx, u[1] + strength * ry)
    rho_next = rho if p.summation_density else rho + params.dt * (scale * sr)
    return u, (x, y, vx, vy, rho, pr), rho_next


def repulsion_one(
    r0sq: float, x: float, y: float, bodies: tuple[tuple[float, float], ...]
) -> tuple[float, float]:
    """The sum of (13) without its strength D, for a robot at (x, y) and its sensed
    bodies, in their order (1/m): sum_b [(r0/r)^12 - (r0/r)^4] x_ab / r^2 over r < r0.
    agent.controller.repulsion is the same for a batch, operation by operation."""
    floor = REPULSION_R2_FLOOR * r0sq
    sx = sy = 0.0
    for bx, by in bodies:
        dx, dy = x - bx, y - by
        r2 = dx * dx + dy * dy
        r2f = r2 if r2 > floor else floor
        s = r0sq / r2f  # (r0/r)^2
        mag = (int_power(s, 6) - int_power(s, 2)) / r2f
        mag = mag if r2 < r0sq else 0.0
        sx = sx + mag * dx
        sy = sy + mag * dy
    return sx, sy
