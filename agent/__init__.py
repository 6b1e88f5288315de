"""envid: tell which previously mapped environment a robot is in, and how sure it is."""

import os

__version__ = "0.1.0"

# envid's matrices are small (a few hundred rows at most): BLAS worker threads only add
# latency and jitter to the fixed-rate loop. Set before numpy is first imported; a value
# the user exported wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
