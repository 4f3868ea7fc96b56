"""vshp_ros: control stack of a variable speed hydropower plant for fast frequency reserves."""

import os

# The estimators and the MPC multiply small matrices every few milliseconds: BLAS threads only
# add wake-up latency (measured 10x slower per step on a loaded 2-core machine). Set before
# numpy is imported; an explicit setting in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

__version__ = "0.1.0"
