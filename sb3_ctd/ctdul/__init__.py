from sb3_ctd.ctdul.ctdul import CTDUL
from sb3_ctd.ctdul.utilization import UTILIZATIONS, DIALUtilization, Utilization

__all__ = ["CTDUL", "UTILIZATIONS", "DIALUtilization", "Utilization"]
