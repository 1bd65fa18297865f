from sb3_ctd.qmix.policies import QMixer, QMixPolicy
from sb3_ctd.qmix.qmix import QMIX

__all__ = ["QMIX", "QMixPolicy", "QMixer"]
