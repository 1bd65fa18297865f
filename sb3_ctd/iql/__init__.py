from sb3_ctd.iql.iql import IQL, IQLMI

__all__ = ["IQL", "IQLMI"]
