"""Whether the user asked for details (`btmg-oc -v`, `logging.getLogger("btmg_oc")` set to
INFO or below, or `BTMG_VERBOSE=1` in the environment): then the libraries' own messages that
btmg-oc quiets by default (Optuna's log, scikit-learn's convergence warnings,
Drake's Meshcat server line) are let through. `-v` sets the variable too, so that a campaign's
worker processes, which start afresh, show them as well.
"""

from __future__ import annotations

import logging
import os

LOGGER = "btmg_oc"
ENV = "BTMG_VERBOSE"


def verbose() -> bool:
    """True when the "btmg_oc" logger is enabled for INFO or `BTMG_VERBOSE` is "1"."""
    return os.environ.get(ENV) == "1" or logging.getLogger(LOGGER).isEnabledFor(logging.INFO)


def ask_for_details() -> None:
    """What `btmg-oc -v` does: every logger at INFO, "btmg_oc" included, on stderr, in this
    process and (through `BTMG_VERBOSE`) in the worker processes it starts."""
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    logging.getLogger(LOGGER).setLevel(logging.INFO)
    os.environ[ENV] = "1"
