"""The `lsf` command line."""

import os

# One BLAS thread per run: the learners' vectors are small, and a multi-threaded OpenBLAS spins
# its threads against the physics on a loaded machine (measured here: a daxpy of 10^4 values
# 35x slower). Runs go parallel by process (make reproduce-10-runs). Set before numpy loads.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
