"""Field speed: batched library throughput and the zenoh field-query round trip.

1. `Field.sample` and `Field.direction` on N random points spread over the domain's
   bounding box (best of R repeats), in points per second. Target >= 1,000,000.
2. The zenoh round trip of one single-point query to `fluidswarm fieldsvc` running as a
   separate process (its own router, `--listen` on loopback), from a client session:
   `Session.get` and a declared `Querier`, median and p99 over Q queries after a
   warm-up, in blocks of BLOCK back-to-back queries per kind, the kinds taking turns.
   Target median <= 250 us; baseline get() p50 ~200 us (docs/benchmarks.md). Taking turns
   with them, the same query to the same service code around a constant field (stub):
   zenoh plus the service's own work, without the field library. Both vary with how
   idle the CPUs are (docs/benchmarks.md).
3. For reference, the round trip of one batch query at the point cap (65,536 points).

Run from the repository root with the package installed (pip install -e .):

    python benchmarks/field_bench.py [--scenario scenarios/fig2_field.toml] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time
from pathlib import Path
from subprocess import DEVNULL

import msgpack
import numpy as np
import zenoh

from fluidswarm.common import wire, zenohconf
from fluidswarm.common.scenario import Scenario, load_scenario
from fluidswarm.fieldsvc import Field
from fluidswarm.fieldsvc.service import DEFAULT_SPIN_US

ROOT = Path(__file__).resolve().parent.parent
RUN = "fieldbench"
BLOCK = 100
"""Queries of one kind in a row: a client querying back to back, as a robot process does
once per tick, while the kinds still take turns often enough to see the same machine."""


def random_points(scn: Scenario, n: int, seed: int = 0) -> np.ndarray:
    """n points uniform over the bounding box of the outer walls, (n, 2) metres."""
    outer = np.array(scn.domain.outer, dtype=np.float64)
    lo, hi = outer.min(axis=0), outer.max(axis=0)
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, 2))


def best_rate(fn, xy: np.ndarray, repeats: int) -> float:
    """Points per second of the fastest of `repeats` calls of fn(xy)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(xy)
        best = min(best, time.perf_counter() - t0)
    return len(xy) / best


# The same service, same spin, around a constant field: the round trip of zenoh plus the
# service's decoding and encoding, without the field library.
STUB_SERVER = """
import sys, numpy as np, zenoh
from fluidswarm.common import zenohconf
from fluidswarm.fieldsvc.service import FieldService
class Constant:
    def sample(self, xy):
        n = len(xy)
        return np.zeros(n), np.zeros((n, 2)), np.zeros(n, dtype=np.int8)
session = zenoh.open(zenohconf.router_config([sys.argv[1]]))
service = FieldService(Constant(), sys.argv[2])
queryable = service.declare(session)
service.drain(queryable.handler, float(sys.argv[3]) * 1e-6)
"""


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def wait_for(proc: subprocess.Popen[bytes], endpoint: str, key: str) -> zenoh.Session:
    """A client session of `endpoint` once `key` answers (fieldsvc solves before listening)."""
    probe = msgpack.packb({"x": 1.0, "y": 1.0})
    deadline = time.monotonic() + 300.0
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"{proc.args} exited with {proc.returncode}")
        try:
            session = zenoh.open(zenohconf.client_config([endpoint], timeout_ms=500))
        except zenoh.ZError:
            continue
        while time.monotonic() < deadline and proc.poll() is None:
            if any(r.ok for r in session.get(key, payload=probe, timeout=1.0)):
                return session
            time.sleep(0.05)
        session.close()
    raise SystemExit(f"{key} did not answer in time")


def timed(get, payload: bytes) -> float:
    """Seconds for one query; get(payload) returns its replies, exactly one value."""
    t0 = time.perf_counter()
    replies = list(get(payload))
    dt = time.perf_counter() - t0
    if len(replies) != 1 or replies[0].ok is None:
        raise SystemExit(f"query failed: {replies}")
    return dt


def first_reply(querier: zenoh.Querier, payload: bytes) -> list[zenoh.Reply]:
    """The first reply, polled for: how a robot waits inside its tick. Blocking on the
    handler adds a thread wake-up (~100-200 us here) and waiting for the channel to
    close adds the query's final message; neither is part of the answer's round trip."""
    handler = querier.get(payload=payload, handler=zenoh.handlers.FifoChannel(4))
    while (reply := handler.try_recv()) is None:
        pass
    return [reply]


def zenoh_bench(
    scn: Scenario, scenario: Path, queries: int, warmup: int, spin_us: float
) -> dict[str, float]:
    """Round trips to fieldsvc and, interleaved so both see the same machine, to a stub."""
    key, stub_key = wire.field_key(RUN), f"{wire.PREFIX}/{RUN}/stub"
    field_at, stub_at = free_endpoint(), free_endpoint()
    cmd = [
        sys.executable,
        "-m",
        "fluidswarm.orchestrator.cli",
        "fieldsvc",
        str(scenario),
        "--run",
        RUN,
    ]
    procs = [
        subprocess.Popen(
            [*cmd, "--listen", field_at, "--spin-us", str(spin_us)], cwd=ROOT, stdout=DEVNULL
        ),
        subprocess.Popen(
            [sys.executable, "-c", STUB_SERVER, stub_at, stub_key, str(spin_us)], cwd=ROOT
        ),
    ]
    sessions: list[zenoh.Session] = []
    try:
        sessions = [wait_for(procs[0], field_at, key), wait_for(procs[1], stub_at, stub_key)]
        field_s, stub_s = sessions
        querier = field_s.declare_querier(key, timeout=5.0)
        kinds = {
            "get": lambda p: field_s.get(key, payload=p, timeout=5.0),
            "querier": lambda p: querier.get(payload=p),
            "querier_poll": lambda p: first_reply(querier, p),
            "stub": lambda p: stub_s.get(stub_key, payload=p, timeout=5.0),
        }
        payloads = [
            wire.encode_field_request(point, batch=False)
            for point in random_points(scn, warmup + queries, seed=1)
        ]
        rtt: dict[str, list[float]] = {name: [] for name in kinds}
        for start in range(0, len(payloads), BLOCK):
            for name, get in kinds.items():
                rtt[name] += [timed(get, p) for p in payloads[start : start + BLOCK]]
        results: dict[str, float] = {}
        for name, seconds in rtt.items():
            us = np.array(seconds[warmup:]) * 1e6
            results[f"{name}_p50_us"] = float(np.median(us))
            results[f"{name}_p99_us"] = float(np.percentile(us, 99))
        big = wire.encode_field_request(random_points(scn, wire.MAX_POINTS, 2), batch=True)
        best = min(
            timed(lambda p: field_s.get(key, payload=p, timeout=30.0), big) for _ in range(5)
        )
        results["batch_cap_best_ms"] = best * 1e3
        results["batch_cap_points_per_s"] = wire.MAX_POINTS / best
    finally:
        for session in sessions:
            session.close()
        stop(procs)
    return results


def stop(procs: list[subprocess.Popen[bytes]]) -> None:
    """SIGTERM every server; one still running after 30 s is a shutdown bug: kill, report."""
    for proc in procs:
        proc.terminate()
    stuck = []
    for proc in procs:
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            stuck.append(proc.args)
    if stuck:
        raise SystemExit(f"ignored SIGTERM for 30 s: {stuck}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "fig2_field.toml")
    parser.add_argument("--points", type=int, default=1_000_000, help="batch size (1e6)")
    parser.add_argument("--repeats", type=int, default=5, help="batch repeats, best kept (5)")
    parser.add_argument("--queries", type=int, default=2000, help="timed queries (2000)")
    parser.add_argument("--warmup", type=int, default=200, help="untimed queries first (200)")
    parser.add_argument(
        "--spin-us",
        type=float,
        default=DEFAULT_SPIN_US,
        help=f"the service's --spin-us ({DEFAULT_SPIN_US})",
    )
    parser.add_argument("--json", type=Path, help="also write the numbers to this file")
    args = parser.parse_args()

    scn = load_scenario(args.scenario)
    field = Field.from_scenario(scn)
    xy = random_points(scn, args.points)
    results: dict[str, float] = {}
    results["sample_points_per_s"] = best_rate(field.sample, xy, args.repeats)
    results["direction_points_per_s"] = best_rate(field.direction, xy, args.repeats)
    results.update(zenoh_bench(scn, args.scenario, args.queries, args.warmup, args.spin_us))

    targets = {
        "sample_points_per_s": ">= 1,000,000",
        "direction_points_per_s": ">= 1,000,000",
        "get_p50_us": "<= 250 (baseline ~200)",
        "querier_p50_us": "<= 250",
        "querier_poll_p50_us": "<= 250 (the robot's way)",
        "stub_p50_us": "same, constant field",
    }
    print(
        f"scenario {scn.name}, {args.points} points x {args.repeats}, "
        f"{args.queries} queries, service --spin-us {args.spin_us:g}"
    )
    for name, value in results.items():
        print(f"{name:28s} {value:14,.1f}   {targets.get(name, '')}")
    if args.json:
        setup = {k: getattr(args, k) for k in ("points", "repeats", "queries", "warmup", "spin_us")}
        args.json.write_text(json.dumps({"scenario": scn.name, **setup, **results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
