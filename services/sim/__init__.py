"""The simulated campus: the robot driver for everything that runs without a robot."""

import os

# The simulator's heavy work is open3d's ray casting on its own thread pool. numpy's BLAS
# would otherwise start threads for tiny (N, 3) @ (3, 3) products, and their spinning slows
# the next ray cast (measured in bench.sim). Set before numpy loads; an explicit setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
