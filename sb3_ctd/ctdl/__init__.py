from sb3_ctd.ctdl.ctdl import CTDL

__all__ = ["CTDL"]
