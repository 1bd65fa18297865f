from sb3_ctd.si.si import SI, influence_reward

__all__ = ["SI", "influence_reward"]
