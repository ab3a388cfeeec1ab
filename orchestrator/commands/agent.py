"""`fluidswarm agent`: one robot process (agent/process.py), as `fluidswarm` runs it.

The robot's command line is defined robot-side, in agent/process.py, and this module
only hands it on: the same robot program also starts without the orchestrator (`python
-m fluidswarm.agent`, and every robot forked by agent/zygote.py parses its arguments with
it), and agent/ never imports orchestrator/ (tests/test_layering.py). One definition,
so `fluidswarm agent` and the robot's own entries take the same options.

Importing it loads the robot's code only (zenoh, msgpack, no numpy):
tests/test_robot_process.py checks.
"""

from __future__ import annotations

import argparse

from fluidswarm.agent import process


def configure(parser: argparse.ArgumentParser) -> None:
    process.configure(parser)


def main(args: argparse.Namespace) -> int:
    return process.main(args)
