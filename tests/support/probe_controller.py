"""A test-only controller that uses every part of the controller API
(tests/test_controllers.py): parameters of each type, keyed uniform and normal draws in
its constructor and at every step, memory, the beacons' senders, ages and values, the
sensed bodies, the field, silent steps (no beacon), telemetry; and a batch twin that
must give its bits. A restarted robot gets a new instance (a new draw, at the restart's
tick)."""

from __future__ import annotations

import numpy as np

from fluidswarm import Action, Controller, Param
from fluidswarm.agent.batch import BatchAction, neighbour_sum


class Probe(Controller):
    """Moves towards its field direction, away from what it senses, and towards the
    beacons it hears weighted by their age; silent every `quiet`-th step."""

    name = "probe"
    beacon = ("x", "y", "memory")
    telemetry = ("memory", "heard", "bodies", "noise")
    uses_field = True
    params = {
        "gain": Param(0.5, above=0.0, unit="1/s^2", doc="pull towards what it hears"),
        "quiet": Param(3, min=1, doc="silent at every quiet-th control step"),
        "loud": Param(True, doc="beacon at all (false: never)"),
        "mode": Param("mean", choices=("mean", "first"), doc="which beacon pulls"),
    }

    def __init__(self, robot) -> None:
        p = robot.params
        self.robot = robot
        self.gain, self.quiet, self.loud, self.first = p.gain, p.quiet, p.loud, p.mode == "first"
        self.memory = robot.random("start") + robot.normal("start", 1)
        self.steps = 0

    def step(self, obs):
        r = self.robot
        (x, y), (vx, vy) = obs.position, obs.velocity
        fx, fy = obs.field
        ax, ay, weights = 0.0, 0.0, 0.0
        for h in obs.heard:
            w = 1.0 / (1.0 + h.age) + 0.001 * (h.sender % 7)
            ax, ay = ax + w * (h.values[0] - x), ay + w * (h.values[1] - y)
            weights = weights + w
            self.memory = self.memory + 0.01 * (h.values[2] - self.memory)
            if self.first:
                break
        if weights > 0.0:
            ax, ay = ax / weights, ay / weights
        bx = by = 0.0
        for qx, qy in obs.bodies:
            dx, dy = x - qx, y - qy
            d2 = dx * dx + dy * dy + 0.01
            bx, by = bx + dx / d2, by + dy / d2
        noise = 0.01 * r.normal("kick") + 0.001 * r.random("kick", obs.tick % 5)
        u = (
            self.gain * ax + 0.3 * fx + 0.05 * bx - vx + noise,
            self.gain * ay + 0.3 * fy + 0.05 * by - vy - noise,
        )
        self.steps += 1
        silent = not self.loud or self.steps % self.quiet == 0
        beacon = None if silent else (x, y, self.memory)
        return Action(
            u, beacon, (self.memory, float(len(obs.heard)), float(len(obs.bodies)), noise)
        )

    @classmethod
    def batch(cls, robots):
        return ProbeBatch(robots)


class ProbeBatch:
    """Probe for every robot at once, with its bits."""

    def __init__(self, robots) -> None:
        p = robots.params
        self.robots = robots
        self.gain, self.quiet, self.loud, self.first = p.gain, p.quiet, p.loud, p.mode == "first"
        self.memory = robots.random("start") + robots.normal("start", 1)
        self.steps = np.zeros(robots.n, np.int64)

    def restart(self, slots) -> None:
        self.memory[slots] = self.robots.random("start", slots=slots) + self.robots.normal(
            "start", 1, slots=slots
        )
        self.steps[slots] = 0

    def step(self, obs):
        r, n = self.robots, len(obs.active)
        x, y = obs.position.T
        vx, vy = obs.velocity.T
        fx, fy = obs.field.T
        h = obs.heard
        valid = h.valid
        if self.first:
            valid = valid & (np.cumsum(valid, axis=0) == 1)
        w = 1.0 / (1.0 + h.age) + 0.001 * (h.sender % 7)
        terms = np.stack([w * (h.values[0] - x), w * (h.values[1] - y), w], axis=1)
        ax, ay, weights = neighbour_sum(terms, valid, np.zeros((3, n)))
        memory = self.memory.copy()
        for k in range(len(valid)):  # the memory's update is sequential per neighbour
            memory = np.where(valid[k], memory + 0.01 * (h.values[2, k] - memory), memory)
        has = weights > 0.0
        ax = np.where(has, ax / np.where(has, weights, 1.0), ax)
        ay = np.where(has, ay / np.where(has, weights, 1.0), ay)
        dx, dy = x - obs.bodies.xy[0], y - obs.bodies.xy[1]
        d2 = dx * dx + dy * dy + 0.01
        bx, by = neighbour_sum(
            np.stack([dx / d2, dy / d2], axis=1), obs.bodies.valid, np.zeros((2, n))
        )
        noise = 0.01 * r.normal("kick") + 0.001 * r.random("kick", obs.tick % 5)
        ux = self.gain * ax + 0.3 * fx + 0.05 * bx - vx + noise
        uy = self.gain * ay + 0.3 * fy + 0.05 * by - vy - noise
        a = obs.active
        steps = np.where(a, self.steps + 1, self.steps)
        self.memory = np.where(a, memory, self.memory)
        self.steps = steps
        sent = a & self.loud & (steps % self.quiet != 0)
        heard = h.valid.sum(axis=0).astype(float)
        telemetry = np.column_stack(
            [memory, heard, obs.bodies.valid.sum(axis=0).astype(float), noise]
        )
        beacon = np.column_stack([x, y, memory])
        return BatchAction(np.column_stack([ux, uy]), beacon, sent, telemetry)
