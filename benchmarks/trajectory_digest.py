"""A digest of every shipped scenario's trajectory, to show a change keeps the bits.

    python benchmarks/trajectory_digest.py > before.txt     # at the previous commit
    python benchmarks/trajectory_digest.py > after.txt      # at this one
    diff before.txt after.txt                               # nothing: the same bits

Each scenario runs in process (`fluidswarm run NAME --quiet`), and the digest is the
sha256 of every array of its trajectory.npz (positions, velocities, controls, telemetry,
the field versions: whatever the record holds), name and bytes, in name order. Options
after `--` go to every run (e.g. `-- --set time.duration=20` for a quicker check).
Progress goes to stderr, one line per scenario with its wall time.
"""

from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fluidswarm.scenarios import names as shipped_names


def digest(trajectory: Path) -> str:
    """sha256 over the name, dtype, shape and bytes of every array, in name order."""
    h = hashlib.sha256()
    with np.load(trajectory, allow_pickle=False) as npz:
        for name in sorted(npz.files):
            a = npz[name]
            h.update(f"{name}:{a.dtype.str}:{a.shape};".encode())
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help="scenarios (default: every shipped one)")
    parser.add_argument("--skip", action="append", default=[], help="a scenario not to run")
    argv = sys.argv[1:] if argv is None else argv
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    args = parser.parse_args(argv[: argv.index("--")] if "--" in argv else argv)
    names = [n for n in (args.names or shipped_names()) if n not in args.skip]
    failed = 0
    for name in names:
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            cmd = [sys.executable, "-m", "fluidswarm.orchestrator.cli", "run", name]
            done = subprocess.run(
                [*cmd, "--out", out, "--quiet", *extra], capture_output=True, text=True
            )
            trajectory = Path(out) / "trajectory.npz"
            if done.returncode not in (0, 1) or not trajectory.exists():
                print(f"{name} FAILED rc={done.returncode}: {done.stderr[-400:]}", file=sys.stderr)
                print(f"{name} failed")
                failed += 1
                continue
            print(f"{name} {digest(trajectory)}", flush=True)
            print(f"{name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
