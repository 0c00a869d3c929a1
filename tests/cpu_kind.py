"""What of the CPU decides the last bits of a record (the study's records replay bit for bit on
the CPU kind that made them)."""


def numpy_has_avx512() -> bool:
    """Whether NumPy runs its own AVX-512 float64 kernels (exp, log, ...) here; without them it
    calls the C library, whose last bits differ from theirs."""
    from numpy._core._multiarray_umath import __cpu_features__

    return bool(__cpu_features__.get("AVX512F"))
