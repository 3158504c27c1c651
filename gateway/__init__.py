"""imu-gateway: the daemon (links, framing, MAVLink publishing, recording)."""

import os

# numpy works on small arrays here (a board's constants, a simulated block, a recording's columns):
# OpenBLAS's thread pool would cost every start of the gateway and its tools 0.1 s of CPU and leave
# idle threads beside the live loop. Set before numpy is first imported; a user's own setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# the package's version, read from here by pyproject.toml (so a start need not import importlib.metadata,
# 50 ms of the gateway's 0.3 s)
__version__ = "0.1.0"
