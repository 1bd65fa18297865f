"""``sb3-ctd experiment ctu-additions``: CTDUL without each of the package's additions (see :mod:`.ctu`)."""

from sb3_ctd.experiments.ctu import main_additions as main

__all__ = ["main"]
