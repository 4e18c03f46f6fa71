"""The `meps-dist` command line and the commands built on the library and the Ray edge: train,
eval, plot and presets (cli.py), bench (bench.py, with workers/ceiling.py), sweep (sweep/) and
report (report.py). The library (meps_dist/) knows nothing of this package."""

import meps_dist  # noqa: F401 - first, so that it pins the BLAS kernel before numpy loads (meps_dist/_blas.py)
