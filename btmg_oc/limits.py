"""The bounds on the work any input can cause, in one place (each error that enforces one
names it). A lower layer's module reads them from here; the CLI checks its options with them
before any work starts."""

from __future__ import annotations

# Counts a command may ask for.
MAX_VARIATIONS = 100_000  # variations of a campaign or a study
MAX_ITERATIONS = 100_000  # BO trials per variation
MAX_ROLLOUTS = 1_000  # rollouts per evaluation: 1,000 episodes of 12 s already take hours
MAX_WORKERS = 256  # processes: each holds a simulator (about 0.6 GB)

# Tree files (BehaviorTree.CPP XML): elements nested in the file and elements in it; in the
# tree built from it, nodes (SubTrees expanded) and their nesting.
MAX_XML_DEPTH = 128
MAX_XML_ELEMENTS = 100_000
MAX_TREE_NODES = 100_000
MAX_TREE_DEPTH = 128

# A model file's arrays and state, unpacked: a GP on 10,000 training points keeps a Cholesky
# factor of 0.8 GB (0.4 GB in the file, packed; it counts at its full size); a file that would
# unpack to more is refused before its arrays are rebuilt.
MAX_MODEL_UNPACKED_BYTES = 2 * 1024**3
