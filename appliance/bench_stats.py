"""Summary of repeated timings: median, min and max per step, in microseconds."""

import numpy as np


def stats(seconds: list[float], steps: int) -> dict:
    us = np.array(seconds) / steps * 1e6
    return {"median": float(np.median(us)), "min": float(us.min()), "max": float(us.max()),
            "repeats": len(seconds)}
