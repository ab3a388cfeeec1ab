"""Field speed: batched library throughput and the zenoh field-query round trip.

1. `Field.sample` and `Field.direction` on N random points spread over the domain's
   bounding box (best of R repeats), in points per second. Target >= 1,000,000.
2. The zenoh round trip of one single-point query to `fluidswarm fieldsvc` running as a
   separate process (its own router, `--listen` on loopback), from a client session:
   `Session.get` and a declared `Querier`, median and p99 over Q queries after a
   warm-up. Target median <= 250 us; platform-notes baseline get() p50 ~200 us.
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

import msgpack
import numpy as np
import zenoh

from common import wire, zenohconf
from common.scenario import Scenario, load_scenario
from fieldsvc import Field

ROOT = Path(__file__).resolve().parent.parent
RUN = "fieldbench"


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


def start_service(scenario: Path) -> tuple[subprocess.Popen[bytes], str]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    cmd = [sys.executable, "-m", "orchestrator.cli", "fieldsvc", str(scenario)]
    proc = subprocess.Popen(
        [*cmd, "--listen", endpoint, "--run", RUN], cwd=ROOT, stdout=subprocess.DEVNULL
    )
    return proc, endpoint


def connect(proc: subprocess.Popen[bytes], endpoint: str, key: str) -> zenoh.Session:
    """A client session once the service answers (the field is solved before it listens)."""
    probe = msgpack.packb({"x": 1.0, "y": 1.0})
    deadline = time.monotonic() + 300.0
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"fieldsvc exited with {proc.returncode}")
        try:
            session = zenoh.open(zenohconf.client_config([endpoint], timeout_ms=500))
        except zenoh.ZError:
            continue
        while time.monotonic() < deadline and proc.poll() is None:
            if any(r.ok for r in session.get(key, payload=probe, timeout=1.0)):
                return session
            time.sleep(0.05)
        session.close()
    raise SystemExit("fieldsvc did not answer in time")


def round_trips(get, payloads: list[bytes]) -> np.ndarray:
    """Seconds per query; get(payload) returns the replies."""
    out = np.empty(len(payloads))
    for i, p in enumerate(payloads):
        t0 = time.perf_counter()
        replies = list(get(p))
        out[i] = time.perf_counter() - t0
        if len(replies) != 1 or replies[0].ok is None:
            raise SystemExit(f"query {i} failed: {replies}")
    return out


def zenoh_bench(scn: Scenario, scenario: Path, queries: int, warmup: int) -> dict[str, float]:
    key = wire.field_key(RUN)
    proc, endpoint = start_service(scenario)
    try:
        session = connect(proc, endpoint, key)
        try:
            xy = random_points(scn, warmup + queries, seed=1)
            payloads = [wire.encode_field_request(p, batch=False) for p in xy]
            results: dict[str, float] = {}
            querier = session.declare_querier(key, timeout=5.0)
            for name, get in (
                ("get", lambda p: session.get(key, payload=p, timeout=5.0)),
                ("querier", lambda p: querier.get(payload=p)),
            ):
                rtt = round_trips(get, payloads)[warmup:] * 1e6
                results[f"{name}_p50_us"] = float(np.median(rtt))
                results[f"{name}_p99_us"] = float(np.percentile(rtt, 99))
            querier.undeclare()
            big = [wire.encode_field_request(random_points(scn, wire.MAX_POINTS, 2), True)] * 5
            batch = round_trips(lambda p: session.get(key, payload=p, timeout=30.0), big)
            results["batch_cap_best_ms"] = float(batch.min() * 1e3)
            results["batch_cap_points_per_s"] = float(wire.MAX_POINTS / batch.min())
        finally:
            session.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "fig2_field.toml")
    parser.add_argument("--points", type=int, default=1_000_000, help="batch size (1e6)")
    parser.add_argument("--repeats", type=int, default=5, help="batch repeats, best kept (5)")
    parser.add_argument("--queries", type=int, default=2000, help="timed queries (2000)")
    parser.add_argument("--warmup", type=int, default=200, help="untimed queries first (200)")
    parser.add_argument("--json", type=Path, help="also write the numbers to this file")
    args = parser.parse_args()

    scn = load_scenario(args.scenario)
    t0 = time.perf_counter()
    field = Field.from_scenario(scn)
    results: dict[str, float] = {"field_build_s": time.perf_counter() - t0}
    xy = random_points(scn, args.points)
    results["sample_points_per_s"] = best_rate(field.sample, xy, args.repeats)
    results["direction_points_per_s"] = best_rate(field.direction, xy, args.repeats)
    results.update(zenoh_bench(scn, args.scenario, args.queries, args.warmup))

    targets = {
        "sample_points_per_s": ">= 1,000,000",
        "direction_points_per_s": ">= 1,000,000",
        "get_p50_us": "<= 250 (baseline ~200)",
        "querier_p50_us": "<= 250",
    }
    print(f"scenario {scn.name}, {args.points} points x {args.repeats}, {args.queries} queries")
    for name, value in results.items():
        print(f"{name:28s} {value:14,.1f}   {targets.get(name, '')}")
    if args.json:
        setup = {k: getattr(args, k) for k in ("points", "repeats", "queries", "warmup")}
        args.json.write_text(json.dumps({"scenario": scn.name, **setup, **results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
