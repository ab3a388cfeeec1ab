"""/proc scans the tests use to check that no process outlives a run."""

from __future__ import annotations

import os
from pathlib import Path


def _stat_fields(entry: Path) -> list[str]:
    """The fields of /proc/PID/stat after the command name: state, ppid, ..."""
    return (entry / "stat").read_text().rsplit(")", 1)[1].split()


def live_children(pid: int | None = None) -> list[int]:
    """Pids of the live processes whose parent is `pid` (default this one; from /proc)."""
    pid = os.getpid() if pid is None else pid
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = _stat_fields(entry)
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(entry.name))
    return out


def processes_with(text: str) -> list[int]:
    """Pids of the live processes but this one whose command line (arguments joined by
    spaces) contains `text`, e.g. an endpoint or a run directory."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ")
            state = _stat_fields(entry)[0]
        except OSError:
            continue
        if text.encode() in cmdline and state != "Z":
            found.append(int(entry.name))
    return found


def robots_of(pid: int | None = None) -> list[int]:
    """Pids of the live robot processes of the run whose orchestrator is `pid` (default
    this process): the children of its robots' zygote (agent/zygote.py)."""
    zygotes = [
        z for z in live_children(pid) if b"agent.zygote" in Path(f"/proc/{z}/cmdline").read_bytes()
    ]
    return sorted(r for z in zygotes for r in live_children(z))
