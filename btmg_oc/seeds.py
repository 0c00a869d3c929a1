"""Seeds derived from a user's seed, so that every random draw of a run follows from it alone."""

from __future__ import annotations

import numpy as np


def latin_hypercube(d: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """n points (n, d) of a Latin hypercube in [0, 1)^d, drawn from a child of `rng`: bit for
    bit `scipy.stats.qmc.LatinHypercube(d=d, seed=rng).random(n)` (scrambled, no
    optimisation), without importing `scipy.stats` (about 0.7 s, the most of a query's start).
    tests/test_seeds.py checks the equality."""
    child = rng.spawn(1)[0]  # as SciPy's engine: a generator of its own, spawned from rng
    samples = child.uniform(size=(n, d))
    perms = np.tile(np.arange(1, n + 1), (d, 1))
    for i in range(d):
        child.shuffle(perms[i, :])
    return (perms.T - samples) / n


def derived_seed(seed: int, index: int, salt: int) -> int:
    """A 32-bit seed for the `index`-th draw of kind `salt` under `seed`: the first word of
    numpy's `SeedSequence([seed, index, salt])` (independent streams for distinct triples)."""
    return int(np.random.SeedSequence([int(seed), int(index), int(salt)]).generate_state(1)[0])


# The salt of each kind of draw, for `derived_seed(seed, index, salt)`: one place, so that no two
# kinds share a stream by accident. Kinds that share a value draw under different seeds (a BO
# study's seed, an episode's seed, a repetition's seed), so their streams stay apart; each value
# is part of what a committed result regenerates from, so none may change.
SALT_SAMPLER = 1  # learn.bo: the sampler of a study's k-th ask (under the study's seed)
SALT_BO_EPISODE = 2  # learn.bo: the episode seed of a study's k-th trial
SALT_ROLLOUT_NOISE = 1  # tasks.base: rollout i's episode seed (under the episode's seed)
SALT_ROLLOUT_START = 2  # tasks.base: rollout i's start randomisation
SALT_VARIATION = 3  # learn.campaign: each variation's BO seed (under the campaign's seed)
SALT_LEARNED = 13  # study.protocol: Learned's campaign seed (under a repetition's seed)
SALT_EPISODE = 17  # study.protocol: a test episode's seed, nominal; shifted settings use + 1
SALT_QUERY = 19  # study.protocol: a query's seed on test variation i
SALT_TEST = 23  # study.protocol: round j of a repetition's test variations
SALT_PERFK_BO = 23  # perf.perfk: the BO study of a PerF+K query (under the query's seed)
SALT_SELECTION = 29  # study.selection: held-out queries; + 1 for their episodes
SALT_POOL = 37  # study.active: the candidate pool of an active campaign's i-th variation


def episode_salt(setting: str) -> int:
    """The salt of a study's test episode seed in `setting`: "nominal" its own, every shifted
    setting the one of "reality" (a partial shift then meets reality's sensing noise)."""
    return SALT_EPISODE + (0 if setting == "nominal" else 1)
