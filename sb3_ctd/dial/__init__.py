from sb3_ctd.dial.dial import DIAL, DIALAlgorithm, dru, with_live_tokens

__all__ = ["DIAL", "DIALAlgorithm", "dru", "with_live_tokens"]
