"""btmg-oc: learn and adapt the parameters of Behavior Trees and Motion Generators (PerF).

Layers, in the direction of the data flow (lower layers never import higher ones):
`robot` -> `bt`, `mg` -> `sim` -> `learn` -> `perf` -> `study`.
"""

from btmg_oc.errors import BtmgError

__version__ = "0.1.0"

__all__ = ["BtmgError", "__version__"]
