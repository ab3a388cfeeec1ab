"""`python -m fluidswarm.agent`: one robot process (the same as `fluidswarm agent`)."""

import sys

from fluidswarm.agent import process

sys.exit(process.main(process.parser().parse_args()))
