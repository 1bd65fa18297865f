from sb3_ctd.obl.obl import OBL

__all__ = ["OBL"]
