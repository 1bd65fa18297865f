from sb3_ctd.iql.iql import IQL

__all__ = ["IQL"]
