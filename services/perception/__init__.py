"""The perception service: open-vocabulary objects in 3D, mover tracks and ego-motion."""

import os

# Set before numpy and open3d load (an explicit setting wins). On a small CPU, open3d's
# OpenMP threads (DBSCAN) gain nothing and, spinning after each call, slow the numpy work
# between calls twofold (measured: ground removal 5 → 11 ms, DBSCAN 13 → 23 ms per sweep on
# 2 cores); numpy's BLAS threads likewise. kiss-icp's TBB threads are set in its config.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
