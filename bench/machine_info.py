"""What machine a benchmark ran on, for the header of its tables."""

from __future__ import annotations

import os
import platform
import time
from typing import Any

import numpy as np


def machine(**extra: Any) -> dict[str, Any]:
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {
        "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(), "cpu_count": os.cpu_count(), "numpy": np.__version__,
        "load_average": [round(v, 2) for v in load], "date": time.strftime("%Y-%m-%d %H:%M:%S"), **extra,
    }
