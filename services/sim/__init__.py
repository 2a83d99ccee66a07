"""The simulated campus: the robot driver for everything that runs without a robot. (Its
thread settings, one BLAS thread beside open3d's ray casting pool, are the package's:
`services/__init__`.)"""
