"""``sb3-ctd experiment ctu-ablation``: CTDUL with one of its parts removed at a time (see :mod:`.ctu`)."""

from sb3_ctd.experiments.ctu import main_ablation as main

__all__ = ["main"]
