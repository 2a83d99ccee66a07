"""The services, one process each (`python -m services.<name>`).

Several of them share the robot's cores, so the native thread pools under numpy (OpenBLAS) and
open3d (OpenMP) default to one thread per process here: with a pool of its own in every
process, each pool's threads spin waiting for work that a single thread does sooner (on 2
cores, perception's ground fit took 16 ms of CPU a sweep with two BLAS threads and 3 ms with
one). `python -m services.<name>` imports this package before numpy loads; set
OMP_NUM_THREADS or OPENBLAS_NUM_THREADS to choose otherwise.
"""

import os

for _pool in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_pool, "1")
