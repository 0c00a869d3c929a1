"""What of the machine decides the last bits of a record, and the kind each shipped record was
made on: a record replays bit for bit where NumPy's SIMD level and the OpenBLAS kernel set are
the ones that made it (`btmg_oc.study.report.numeric_kind`)."""

from btmg_oc.study.report import numeric_kind

# 2026-12-25's AMD EPYC with AVX-512 whose OpenBLAS is set to its Haswell kernels: the final
# study with the gp-numpy sampler and push's shipped campaign (its repetition 0's training
# campaign). Obstacle's shipped campaign replays on any kind (tests/test_regeneration.py).
EPYC_AVX512 = {"numpy_simd": "X86_V4", "blas_kernel": "Haswell"}


def is_kind(kind: dict[str, str], blas_only: bool = False) -> bool:
    """Whether this machine is of `kind` (only its OpenBLAS kernel set, with `blas_only`)."""
    here = numeric_kind()
    return all(here[k] == v for k, v in kind.items() if not blas_only or k == "blas_kernel")


def describe() -> str:
    here = numeric_kind()
    return f"NumPy {here['numpy_simd']}, OpenBLAS {here['blas_kernel']}"
