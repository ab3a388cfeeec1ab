"""The orchestrator's container of a deployment, whatever started it (a compose project
or a swarm stack): follow its log and progress until it exits, stop it, copy its run
record out. Every call goes through `docker` on this host, so the container must run
here (a swarm stack places its orchestrator on the node that deploys it).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from fluidswarm.orchestrator.deploy.image import DeployError, quiet, run

RECORD = "/record/run"
"""Where the orchestrator writes its record: the deployment's `record` volume."""
POLL_S = 3.0
STOP_TIMEOUT_S = 20
"""docker stop grace: the orchestrator needs a moment to write its partial record."""
LAST_TICK = (
    "import glob, numpy as np\n"
    f"f = sorted(glob.glob('{RECORD}/frames/chunk_*.npz'))\n"
    "print(int(np.load(f[-1])['tick'][-1]) if f else -1)\n"
)
"""Run inside the orchestrator: the last tick its record has flushed (progress)."""


class OrchestratorContainer:
    """The running orchestrator of one deployment, by container id."""

    def __init__(self, container: str) -> None:
        self.id = container
        self.shown = 0  # log lines printed so far

    def state(self) -> tuple[str, int]:
        """docker's status of the container and its exit code."""
        fmt = "{{.State.Status}} {{.State.ExitCode}}"
        status, code = run(["docker", "inspect", "-f", fmt, self.id]).stdout.split()
        return status, int(code)

    def wait(self, ticks: int, timeout: float) -> int:
        """Until the orchestrator exits (its exit code), printing its log and progress."""
        deadline = time.monotonic() + timeout
        last = ""
        while True:
            status, code = self.state()
            self.show_log(self._exec(["cat", f"{RECORD}/log.txt"]))
            if status in ("exited", "dead"):
                if code != 0:
                    print(self.logs(), file=sys.stderr)
                    print(f"deploy: the orchestrator exited with {code}", file=sys.stderr)
                return code
            tick = self._exec(["python3", "-c", LAST_TICK]).strip()
            if tick.lstrip("-").isdigit() and int(tick) >= 0 and tick != last:
                last = tick
                percent = 100 * int(tick) / max(ticks, 1)
                print(f"  tick {tick}/{ticks} ({percent:.0f} %)")
            if time.monotonic() > deadline:
                raise DeployError(f"the run did not finish within {timeout:g} s")
            time.sleep(POLL_S)

    def show_log(self, text: str) -> None:
        """Print the lines of the orchestrator's log.txt not printed yet."""
        lines = text.splitlines()
        for line in lines[self.shown :]:
            print(f"  {line}")
        self.shown = max(self.shown, len(lines))

    def _exec(self, argv: list[str]) -> str:
        """Output of a command in the running orchestrator ('' if it fails or has exited)."""
        done = subprocess.run(["docker", "exec", self.id, *argv], capture_output=True, text=True)
        return done.stdout if done.returncode == 0 else ""

    def logs(self) -> str:
        done = subprocess.run(
            ["docker", "logs", "--tail", "30", self.id], capture_output=True, text=True
        )
        return done.stdout + done.stderr

    def stop(self) -> None:
        """SIGTERM: a running orchestrator stops its robots and writes a partial record."""
        quiet(["docker", "stop", "-t", str(STOP_TIMEOUT_S), self.id])

    def copy_record(self, out: Path) -> bool:
        """Copy the record out of the orchestrator's volume; False if there is none."""
        out.mkdir(parents=True, exist_ok=True)
        done = subprocess.run(
            ["docker", "cp", f"{self.id}:{RECORD}/.", str(out)], capture_output=True
        )
        return done.returncode == 0
