"""`python -m fluidswarm.agent`: one robot process (the same as `fluidswarm agent`)."""

import argparse
import sys

from fluidswarm.agent import process

parser = argparse.ArgumentParser(prog="fluidswarm agent", description=process.__doc__)
process.configure(parser)
sys.exit(process.main(parser.parse_args()))
