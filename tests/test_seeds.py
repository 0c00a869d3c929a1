"""The project's own Latin hypercube equals SciPy's bit for bit (the study's query starts and
training variations were drawn with SciPy's)."""

import numpy as np
import pytest
from scipy.stats import qmc

from btmg_oc.seeds import latin_hypercube


@pytest.mark.parametrize("d", [1, 2, 3, 6, 9])
@pytest.mark.parametrize("n", [0, 1, 3, 5, 20, 64])
def test_latin_hypercube_is_scipys_bit_for_bit(d, n):
    for seed in range(4):
        theirs, ours = np.random.default_rng(seed), np.random.default_rng(seed)
        # twice from the same generator: each draw spawns a child of it, as SciPy's engine does
        for _ in range(2):
            a = qmc.LatinHypercube(d=d, seed=theirs).random(n)
            b = latin_hypercube(d, n, ours)
            assert a.shape == b.shape == (n, d)
            np.testing.assert_array_equal(a, b)


def test_latin_hypercube_stratifies_each_dimension():
    u = latin_hypercube(3, 10, np.random.default_rng(1))
    assert ((u >= 0) & (u < 1)).all()
    for column in u.T:
        assert sorted(np.floor(column * 10).astype(int)) == list(range(10))
