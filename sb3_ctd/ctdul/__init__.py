from sb3_ctd.ctdul.ctdul import CTDUL

__all__ = ["CTDUL"]
