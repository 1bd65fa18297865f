from sb3_ctd.dial.dial import DIAL

__all__ = ["DIAL"]
