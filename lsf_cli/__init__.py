"""The `lsf` command line."""

from lsf.arithmetic import set_up

# Before numpy loads: one BLAS thread, and the same BLAS kernels and numpy SIMD paths on every
# x86-64 machine with AVX2 and FMA (lsf/arithmetic.py). Runs go parallel by process.
set_up()
