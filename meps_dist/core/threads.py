"""One BLAS thread for the learner's arithmetic, so that a seed gives the same numbers in any process.

OpenBLAS splits a long matrix product across its threads, and the split changes how some sums
round: ARS's update on Humanoid-v5 (230 directions of 5,916 parameters) is such a product. The
Humanoid run trained in a `meps-dist sweep` trial, a Ray actor, where Ray sets one thread
(OMP_NUM_THREADS=1); replayed from its checkpoint in a driver process whose BLAS had both of the
machine's cores, its second iteration differed in the last digits (experiments/reproduction/reeval.py), and
with one thread it matched. So the learner computes on one BLAS thread wherever it runs: a
`meps-dist train` driver, a sweep trial, a notebook, and the serial executor's rollouts, as the
Ray workers do. Its products are small beside the rollouts; CMA-ES's eigendecompositions at
thousands of parameters are the exception that one thread may slow. threadpoolctl (joblib's) is
the one portable way to set the thread count after numpy has loaded its BLAS.
"""

from __future__ import annotations

from threadpoolctl import ThreadpoolController

_controller: ThreadpoolController | None = None


def one_blas_thread():
    """A context in which numpy's BLAS runs on one thread; the process's setting is put back after."""
    global _controller
    if _controller is None:
        _controller = ThreadpoolController()  # the BLAS libraries loaded by now: numpy's (the learner imports numpy)
    return _controller.limit(limits=1, user_api="blas")
