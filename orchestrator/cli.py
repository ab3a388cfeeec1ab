"""The `fluidswarm` command: one subcommand per role or task.

Every subcommand's command line is a module of orchestrator/commands/ with
`configure(parser)` and `main(args)`; the module is imported only when chosen, so
`fluidswarm agent` never loads plotting or meshing code and `fluidswarm --help` stays
fast. This module itself is the entry point of every robot process a container starts
(`fluidswarm agent`): it imports nothing heavy (no pydantic, shapely or scipy;
tests/test_validate.py and tests/test_robot_process.py check).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

from fluidswarm.common.errors import (
    ClusterError,
    ControllerError,
    EmulationError,
    RecordError,
    ScenarioError,
)
from fluidswarm.common.version import fluidswarm_version

# name -> (module with configure(parser) and main(args), one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("fluidswarm.orchestrator.commands.run", "run a scenario and write a run record"),
    "validate": (
        "fluidswarm.orchestrator.commands.validate",
        "check a scenario; print it resolved, with its derived quantities",
    ),
    "sweep": (
        "fluidswarm.orchestrator.commands.sweep",
        "run a grid of runs over scenario keys and seeds, and report",
    ),
    "field": (
        "fluidswarm.orchestrator.commands.field",
        "solve a scenario's field: plot it (paper Fig. 2) or sample it",
    ),
    "fieldsvc": (
        "fluidswarm.orchestrator.commands.fieldsvc",
        "serve a scenario's field as a zenoh queryable",
    ),
    "router": (
        "fluidswarm.orchestrator.commands.router",
        "a standalone zenoh router (for deployments)",
    ),
    "deploy": (
        "fluidswarm.orchestrator.commands.deploy",
        "run a scenario as containers: one per robot (docker)",
    ),
    "render": (
        "fluidswarm.orchestrator.commands.render",
        "draw a run record's figures again (snapshots, convergence, GIF or MP4); CSV",
    ),
    "view": (
        "fluidswarm.orchestrator.commands.view",
        "the swarm in a web browser: replay a record, or attach to a running emulation",
    ),
    "agent": (
        "fluidswarm.orchestrator.commands.agent",
        "one robot process (run --engine processes starts them; or start them yourself)",
    ),
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The parser of `fluidswarm ARGV...`: the options of the subcommand `argv` chooses
    only (its module imported), the others named with their help."""
    parser = argparse.ArgumentParser(
        prog="fluidswarm",
        description=(
            "Decentralised, message-passing swarm emulator: your swarm algorithm as one "
            "controller per robot, each robot an OS process over Eclipse Zenoh through an "
            "emulated radio, bit for bit a deterministic single-process run. The paper's "
            "law (Pimenta et al. 2007, robots as SPH particles steered by a FEM field) is "
            "the default controller."
        ),
        epilog="Run 'fluidswarm COMMAND --help' for the options of one command. A "
        "SCENARIO is a TOML file or the name of a shipped scenario (fig3_circle_obstacle).",
    )
    parser.add_argument("--version", action=_Version, nargs=0, help="print the version and exit")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="on an unexpected error, print its traceback (otherwise one line says what "
        "failed and where the traceback was written); also FLUIDSWARM_DEBUG=1",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    chosen = _chosen(argv)
    for name, (module, helptext) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=helptext, description=helptext)
        if name == chosen:
            importlib.import_module(module).configure(p)
        p.set_defaults(_module=module)
    return parser


class _Version(argparse.Action):
    """--version, read from the installed package's metadata only when asked for
    (common.version loads importlib.metadata then, not in every robot process)."""

    def __call__(self, parser: argparse.ArgumentParser, *_: object) -> None:
        print(f"fluidswarm {fluidswarm_version()}")
        parser.exit()


def _chosen(argv: list[str]) -> str | None:
    for a in argv:
        if not a.startswith("-"):
            return a if a in SUBCOMMANDS else None
    return None


def main(argv: list[str] | None = None) -> int:
    """`fluidswarm ARGV...` (the process's own arguments if None): the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv).parse_args(argv)
    args._argv = argv  # the command line as given (a sweep records it in sweep.json)
    module = importlib.import_module(args._module)
    try:
        return int(module.main(args) or 0)
    except (ScenarioError, RecordError, ClusterError) as err:
        for line in str(err).splitlines():  # one problem a line, each named by command
            print(f"fluidswarm {args.command}: {line}", file=sys.stderr)
        return 2
    except ControllerError as err:
        print(f"fluidswarm {args.command}: error: {err}", file=sys.stderr)
        if err.detail:  # in process: the controller's own traceback
            print(err.detail, file=sys.stderr, end="")
        if (out := getattr(args, "out", None)) is not None:
            print(f"fluidswarm {args.command}: the record {out} is marked failed and keeps its "
                  "frames so far", file=sys.stderr)  # fmt: skip
        return 1
    except EmulationError as err:
        print(f"fluidswarm {args.command}: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"fluidswarm {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (`| head`): not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except Exception as err:  # a bug, or something no check foresaw: said in one line
        if args.debug or os.environ.get("FLUIDSWARM_DEBUG") == "1":
            raise
        print(f"fluidswarm {args.command}: {unexpected(err, args)}", file=sys.stderr)
        return 3


def unexpected(err: BaseException, args: argparse.Namespace) -> str:
    """One line for an exception no command expects: what failed and where (the
    innermost frame of fluidswarm's own code), and the file its traceback went to (the
    run record's folder if the command has one, else the temporary folder)."""
    import tempfile
    import time
    import traceback

    frames = traceback.extract_tb(err.__traceback__)
    ours = [f for f in frames if "fluidswarm" in f.filename] or frames
    where = f" in {Path(ours[-1].filename).name}:{ours[-1].lineno}" if ours else ""
    out = getattr(args, "out", None)
    folder = Path(out) if out is not None and Path(out).is_dir() else Path(tempfile.gettempdir())
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = folder / f"fluidswarm-{args.command}-error-{stamp}-{os.getpid()}.txt"
    try:
        path.write_text("".join(traceback.format_exception(err)))
        told = f"the traceback is in {path}"
    except OSError:
        told = "the traceback could not be written"
    return (
        f"unexpected error: {type(err).__name__}: {err}{where}; {told} (or run "
        f"`fluidswarm --debug {args.command} ...`); please report it"
    )


if __name__ == "__main__":
    sys.exit(main())
