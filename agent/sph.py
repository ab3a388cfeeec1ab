"""SPH of one robot's neighbourhood: kernel (3), equation of state (6)-(8), viscosity (4)-(5).

Equation numbers are those of docs/equations.md (../shared/design/equations.md). Units:
lengths in metres, times in seconds, densities in kg/m^2 (2-D), pressures in kg/s^2.

Every function is elementwise over numpy arrays of any shape, so a robot evaluated in a
batch of one and in a batch of all robots goes through the same floating-point operations
and gets the same bits. That rules out transcendental functions (numpy picks SIMD or
libm implementations by array size and alignment, with different last bits): powers are
products, square roots are IEEE-exact. Neighbour sums are accumulated one neighbour at a
time in the order of the neighbour columns (`neighbour_sum`), never by a reduction whose
association depends on the array length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from common.scenario import Scenario

KERNEL_NORM_2D = 10.0 / (7.0 * math.pi)
"""s h^2 of the 2-D cubic spline (3): the kernel integrates to 1 over the plane."""


@dataclass(frozen=True)
class SphParams:
    """The SPH constants of a scenario, resolved (eqs. (2)-(8), choices A1-A3).

    b is the Tait stiffness B = 200 rho0 g H / gamma (6); c0 = sqrt(200 g H) (7).
    """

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

    @classmethod
    def from_scenario(cls, scn: Scenario) -> SphParams:
        s = scn.sph
        if s.gamma != int(s.gamma):
            # (rho/rho0)^gamma and ^((gamma-1)/2) must be products and square roots to be
            # bit-identical in every batch; a fractional gamma would need pow().
            raise ValueError(f"sph.gamma must be a whole number, not {s.gamma}")
        depth = 200.0 * s.g * s.max_depth
        return cls(
            h=s.h,
            mass=s.mass,
            rho0=s.rho0,
            gamma=int(s.gamma),
            b=s.rho0 * depth / s.gamma,
            c0=math.sqrt(depth),
            alpha=s.alpha,
            beta=s.beta,
            eta=s.eta,
            summation_density=s.density == "summation",
            per_robot_sound_speed=s.sound_speed == "per_robot",
            clip_negative_pressure=s.clip_negative_pressure,
        )


def int_power(x: np.ndarray, n: int) -> np.ndarray:
    """x**n for a whole n >= 1 by repeated squaring (a fixed product sequence for each n)."""
    result: np.ndarray | None = None
    base = x
    while True:
        if n & 1:
            result = base if result is None else result * base
        n >>= 1
        if not n:
            return result
        base = base * base


def half_power(x: np.ndarray, e2: int) -> np.ndarray:
    """x**(e2/2) for a whole e2 >= 0: a product times sqrt(x) when e2 is odd."""
    whole = int_power(x, e2 // 2) if e2 >= 2 else np.ones_like(x)
    return whole * np.sqrt(x) if e2 & 1 else whole


def kernel(r: np.ndarray, h: float) -> np.ndarray:
    """W(r, h) of the 2-D cubic spline, eq. (3); zero for r >= 2h. Units 1/m^2."""
    return kernel_and_gradient(r, h)[0]


def kernel_at_zero(h: float) -> float:
    """W(0, h) = 10 / (7 pi h^2): the self term of the summation density (2)."""
    return KERNEL_NORM_2D / (h * h)


def kernel_gradient_factor(r: np.ndarray, h: float) -> np.ndarray:
    """F(r) = (dW/dr)(r, h) / r, so that grad_a W_ab = F(r_ab) x_ab, eq. (3). Units 1/m^4."""
    return kernel_and_gradient(r, h)[1]


def kernel_and_gradient(r: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """W(r, h) and F(r) = (dW/dr)(r, h) / r of the cubic spline (3), sharing the work.

    F is written without dividing by r inside the core (q < 1): it is finite at r = 0,
    where grad W itself is 0 (coincident robots feel no kernel force). Beyond 2h both
    are exactly zero (t = 0).
    """
    q = r / h
    t = np.maximum(2.0 - q, 0.0)
    core = q < 1.0
    tt = t * t
    w = np.where(core, 1.0 - q * q * (1.5 - 0.75 * q), 0.25 * (tt * t))
    # r >= h on the outer branch, so the guard only keeps the unselected lanes finite.
    f = np.where(core, 2.25 * q - 3.0, (-0.75 * tt) * (h / np.maximum(r, h)))
    return (KERNEL_NORM_2D / (h * h)) * w, (KERNEL_NORM_2D / (h * h * h * h)) * f


def pressure(rho: np.ndarray, p: SphParams) -> np.ndarray:
    """Tait equation of state (8): P = B ((rho/rho0)^gamma - 1), clipped at 0 under A3."""
    pr = p.b * (int_power(rho / p.rho0, p.gamma) - 1.0)
    return np.maximum(pr, 0.0) if p.clip_negative_pressure else pr


def sound_speed(rho: np.ndarray, p: SphParams) -> np.ndarray:
    """c = c0 (rho/rho0)^((gamma-1)/2), eqs. (6)-(7); the constant c0 under A2."""
    if not p.per_robot_sound_speed:
        return np.full_like(rho, p.c0)
    return p.c0 * half_power(rho / p.rho0, p.gamma - 1)


def viscosity(
    vdotx: np.ndarray,
    r2: np.ndarray,
    cbar: np.ndarray,
    rhobar: np.ndarray,
    p: SphParams,
) -> np.ndarray:
    """Monaghan's artificial viscosity Pi_ab, eqs. (4)-(5); zero for separating pairs.

    vdotx = v_ab . x_ab (m^2/s), r2 = r_ab^2, cbar and rhobar the pair means.
    """
    mu = p.h * vdotx / (r2 + p.eta * p.eta)
    pi = (-p.alpha * cbar * mu + p.beta * (mu * mu)) / rhobar
    return np.where(vdotx < 0.0, pi, 0.0)


def neighbour_sum(terms: np.ndarray, valid: np.ndarray, start: np.ndarray) -> np.ndarray:
    """start + terms[0] + terms[1] + ..., added one neighbour column at a time, in order.

    terms (K, ..., n) and valid (K, n): column k holds neighbour k of every robot (the
    robot axis last), in the canonical order (ascending sender slot); start (..., n) is
    finite and never -0.0 (a self term, or +0.0). Padding (invalid entries) is replaced
    by +0.0, which leaves any such partial sum unchanged to the bit, so a robot's result
    is the same for any amount of padding, i.e. in any batch. The sum is
    np.add.accumulate, which is defined as the sequential recurrence
    s_k = s_(k-1) + t_k (no pairwise reassociation, unlike np.sum).
    """
    if not len(terms):
        return start
    mask = valid.reshape(valid.shape[:1] + (1,) * (terms.ndim - 2) + valid.shape[1:])
    column = np.where(mask, terms, 0.0)
    return np.add.accumulate(np.concatenate([start[None], column]), axis=0)[-1]
