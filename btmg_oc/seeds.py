"""Seeds derived from a user's seed, so that every random draw of a run follows from it alone."""

from __future__ import annotations

import numpy as np


def derived_seed(seed: int, index: int, salt: int) -> int:
    """A 32-bit seed for the `index`-th draw of kind `salt` under `seed`: the first word of
    numpy's `SeedSequence([seed, index, salt])` (independent streams for distinct triples)."""
    return int(np.random.SeedSequence([int(seed), int(index), int(salt)]).generate_state(1)[0])
