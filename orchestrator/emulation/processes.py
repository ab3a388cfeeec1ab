"""The robot and field service processes an emulation owns, as the faults act on them:
a kill kills a robot's process, a restart starts a new one, an outage stops the field
service and starts it again (orchestrator.supervision.Children runs them)."""

from __future__ import annotations

from fluidswarm.orchestrator.supervision import Children

FIELDSVC = "fieldsvc"
"""The field service's name among the children."""


class Processes:
    """The children of this orchestrator (None: it owns no robot processes, as when they
    run elsewhere) and how to start one more robot process (`agent_argv`)."""

    def __init__(self) -> None:
        self.children: Children | None = None
        self.agent_argv: list[str] = []

    def name_of(self, pid: int) -> str | None:
        """The child with this pid (None: not ours)."""
        return self.children.by_pid(pid) if self.children else None

    def log_of(self, pid: int) -> str:
        """Where the process with this pid writes its log ("" when not ours)."""
        name = self.name_of(pid)
        return "" if name is None else str(self.children.log_dir / f"{name}.log")

    def exited(self, pid: int) -> bool:
        """True if the process is a child of ours that has exited."""
        name = self.name_of(pid)
        return name is not None and self.children.procs[name].poll() is not None

    def kill(self, pid: int) -> bool:
        """SIGKILL the process if it is our child; False if it is not."""
        name = self.name_of(pid)
        if name is not None:
            self.children.kill(name)
        return name is not None

    def start_robot(self, slot: int, restarts: int) -> None:
        """One more robot process, to take `slot` again after its restarts-th restart."""
        self.children.start(f"agent-{slot:04d}-restart{restarts}", self.agent_argv)

    def tolerate_all(self) -> None:
        """Every child so far may exit during the run (a restarted robot once admitted)."""
        self.children.tolerated.update(self.children.procs)

    def stop_field(self) -> None:
        self.children.terminate(FIELDSVC)

    def start_field(self) -> None:
        self.children.restart(FIELDSVC)
