from sb3_ctd.maa2c.maa2c import MAA2C
from sb3_ctd.maa2c.policies import MAA2CPolicy, StateCritic

__all__ = ["MAA2C", "MAA2CPolicy", "StateCritic"]
