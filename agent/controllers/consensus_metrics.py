"""The `consensus` controller's metrics: how far the robots are from agreeing, how fast that
distance shrinks, and what theory predicts for it (docs/metrics.md).

With x(k) the values after control step k and xbar(k) their mean, the disagreement is
delta(k) = ||x(k) - xbar(k) 1||_2. On a fixed undirected graph with Laplacian L and
eigenvalues 0 = lambda_1 <= lambda_2 <= ... <= lambda_n, x(k+1) = (I - eps L) x(k) keeps
the mean and shrinks delta asymptotically by

    rho = max(|1 - eps lambda_2|, |1 - eps lambda_n|)        per step

(Olfati-Saber, Fax and Murray, Proc. IEEE 95(1), 2007, Section II.C), and diverges when
eps > 2 / lambda_n. The prediction here is that of the radio-range graph of the robots at
their start positions (they hold still), over the robots alive at the end.

Loaded only by the orchestrator (numpy, scipy).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from fluidswarm.common.graph import components, laplacian

if TYPE_CHECKING:
    from fluidswarm.common.runresult import RunResult

FLOOR = 1e-9
"""The decay is fitted over the frames where delta is above this share of its start (and
of 1e-12 absolute): below, rounding, not the graph, sets the rate."""
TRANSIENT = 0.2
"""The first fifth of those frames is left out of the fit: the slowest mode must
dominate before its rate shows."""


def disagreement(values: np.ndarray) -> np.ndarray:
    """delta per frame of values (T, N): the 2-norm of the deviation from the mean."""
    dev = values - values.mean(axis=1, keepdims=True)
    return np.sqrt((dev * dev).sum(axis=1))


def predicted_rate(eigenvalues: np.ndarray, epsilon: float) -> float:
    """max(|1 - eps lambda_2|, |1 - eps lambda_n|) of a connected graph's Laplacian."""
    return float(max(abs(1.0 - epsilon * eigenvalues[1]), abs(1.0 - epsilon * eigenvalues[-1])))


def fitted_rate(steps: np.ndarray, delta: np.ndarray) -> float | None:
    """The per-step factor of delta: exp of the least-squares slope of log delta against
    the control step, over the frames above the floor after the transient (None: fewer
    than 3 such frames)."""
    if not len(delta):
        return None
    usable = (delta > FLOOR * delta[0]) & (delta > 1e-12) & np.isfinite(delta)
    idx = np.flatnonzero(usable)
    if len(idx) and not usable[: idx[-1] + 1].all():
        idx = idx[: np.argmin(usable[: idx[-1] + 1])]  # up to the first frame below it
    idx = idx[int(TRANSIENT * len(idx)) :]
    if len(idx) < 3:
        return None
    slope = np.polyfit(steps[idx].astype(float), np.log(delta[idx]), 1)[0]
    return float(np.exp(slope))


def delayed_rate(
    lap: np.ndarray, epsilon: float, weights: np.ndarray, own: float | None = None
) -> float:
    """The per-step factor of the slowest mode of the delayed iteration

        x(k+1) = x(k) + eps (sum_m w_m A x(k - m) - own D x(k))

    (A the adjacency and D the degrees of the Laplacian `lap`; w_m = weights[m], the share
    of a neighbour's value that is m steps older than with a perfect radio; own defaults
    to sum_m w_m): the largest modulus of the eigenvalues of its companion matrix, of
    dimension n len(weights), but the 1 of the agreement. With weights = (1,) it is
    `predicted_rate`; with a 1 at m = latency, a transmission delay of `latency` steps
    on the neighbours' values only (the robot's own is current)."""
    n, depth = len(lap), len(weights)
    degree = np.diag(lap)
    adjacency = np.diag(degree) - lap
    own = float(np.sum(weights)) if own is None else own
    big = np.zeros((n * depth, n * depth))
    big[:n, :n] = np.eye(n) - epsilon * own * np.diag(degree)
    for m, w in enumerate(weights):
        big[:n, m * n : (m + 1) * n] += epsilon * w * adjacency
    for m in range(1, depth):
        big[m * n : (m + 1) * n, (m - 1) * n : m * n] = np.eye(n)
    eig = np.linalg.eigvals(big)
    rest = np.delete(eig, np.argmin(np.abs(eig - 1.0)))
    return float(np.abs(rest).max()) if len(rest) else 0.0


def radio_weights(latency: int, loss: float, max_beacon_age: int) -> tuple[np.ndarray, float]:
    """(weights, own) of `delayed_rate` for a radio with a fixed `latency` (ticks) and
    Bernoulli `loss`, a control step every tick, in the mean (each link's staleness
    replaced by its distribution): a beacon sent at step k is held from step k + 1 +
    latency until it is older than max_beacon_age ticks; the value a robot holds of a
    neighbour is m steps older than the latency's with probability (1 - loss) loss^m,
    m = 0 .. max_beacon_age - latency - 1, and none (the neighbour drops out of the sum)
    with probability loss^(max_beacon_age - latency)."""
    hold = max_beacon_age - latency
    if hold < 1:
        return np.zeros(1), 0.0  # every beacon is forgotten as it is released: deaf
    if loss == 0.0:
        hold = 1  # the newest beacon is always there: no older value is ever used
    weights = np.zeros(latency + hold)
    weights[latency:] = (1.0 - loss) * loss ** np.arange(hold)
    return weights, float(1.0 - loss**hold)


def delayed_average(x0: np.ndarray, lap: np.ndarray, epsilon: float, latency: int) -> float:
    """The value the robots agree on with a transmission delay of `latency` steps on the
    neighbours' values (and the robot's own current), starting from x0 and hearing nothing
    for the first `latency` steps, as the radio does: the iteration keeps
    Q(k) = sum_i x_i(k) + eps sum_i d_i sum_{m=1..latency} x_i(k - m), so the agreement
    is the weighted average sum_i (1 + eps latency d_i) x0_i / sum_i (1 + eps latency d_i)
    of the initial values, d_i the degrees: not their average when the degrees differ."""
    weight = 1.0 + epsilon * latency * np.diag(lap)
    return float((weight * x0).sum() / weight.sum())


def metrics(run: RunResult) -> dict[str, Any]:
    """The consensus metrics of a run (over the robots alive at the end)."""
    alive = run.survivors()
    scn = alive.scenario
    values = alive.telemetry["value"]
    n = values.shape[1]
    # From the first frame at which every robot has a value (in real time the first
    # controls come in over a few ticks; before, a robot's telemetry is NaN).
    known = np.flatnonzero(np.isfinite(values).all(axis=1))
    if n == 0 or not len(known):
        return {}
    values = values[known[0] :]
    steps = alive.tick[known[0] :] // scn.period_ticks  # the control step of each frame
    delta = disagreement(values)  # NaN at a frame where a restarted robot has none yet
    x0 = alive.x[0]
    epsilon = float(scn.controller.params.get("epsilon", 0.0))
    lap = laplacian(x0, scn.control.comm_range)
    spectrum = np.linalg.eigvalsh(lap)
    count, _ = components(x0, scn.control.comm_range)
    connected = count == 1 and n > 1
    predicted = predicted_rate(spectrum, epsilon) if connected else None
    lam_n = float(spectrum[-1]) if n > 1 else 0.0
    initial_average = float(values[0].mean())
    final = values[-1]
    honest = _honest(run)[known[0] :]
    low, high = honest[0].min(), honest[0].max()
    return {
        "disagreement_initial": float(delta[0]),
        "disagreement_final": float(delta[-1]),
        "disagreement_ratio": float(delta[-1] / delta[0]) if delta[0] > 0 else None,
        "decay_measured": fitted_rate(steps, delta),
        "decay_predicted": predicted,
        "lambda_2": float(spectrum[1]) if n > 1 else None,
        "lambda_n": lam_n,
        "max_degree": int(lap.diagonal().max()),
        "epsilon_stable_below": 2.0 / lam_n if lam_n > 0 else None,
        "diverged": bool(delta[-1] > delta[0]),
        "start_graph_components": int(count),
        "initial_average": initial_average,
        "final_average": float(final.mean()),
        "final_spread": float(final.max() - final.min()),
        "average_drift": float(final.mean() - initial_average),
        "honest_spread_initial": float(high - low),
        "honest_spread_final": float(honest[-1].max() - honest[-1].min()),
        "honest_in_initial_range": bool(
            ((honest[-1] >= low - RANGE_TOLERANCE) & (honest[-1] <= high + RANGE_TOLERANCE)).all()
        ),
        "honest_final_average": float(honest[-1].mean()),
    }


RANGE_TOLERANCE = 1e-12
"""How far past the honest robots' initial range a final value may lie and still count
as inside it: rounding of the updates, not a liar's pull."""


def _honest(run: RunResult) -> np.ndarray:
    """The values (T, H) of the honest robots alive at the end: every robot but those
    that lie at some time (common.groups.ever_adversaries); all alive if none is."""
    from fluidswarm.common.groups import ever_adversaries

    keep = run.alive & ~ever_adversaries(run.scenario)
    if not keep.any():
        keep = run.alive
    return run.telemetry["value"][:, keep]
