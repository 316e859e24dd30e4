"""What a campaign's rows add up to: counts and distributions."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

DISTRIBUTION_KEYS = ("min", "median", "p95", "max")


def distribution(values: Sequence[float | None]) -> dict[str, float | int | None]:
    """min, median, 95th percentile and max of the values that are not None, and how many."""
    x = np.array([v for v in values if v is not None], dtype=float)
    if not len(x):
        return {"count": 0, **dict.fromkeys(DISTRIBUTION_KEYS)}
    return {
        "count": int(len(x)),
        "min": float(x.min()),
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "max": float(x.max()),
    }


def below_d(row: dict[str, Any]) -> bool:
    """Whether some pair came closer than D in the run."""
    sep, d = row.get("min_separation_m"), row.get("D_m")
    return sep is not None and d is not None and sep < d


def is_failure(row: dict[str, Any]) -> bool:
    """A run that did not arrive, or came closer than D."""
    return not row.get("reached") or below_d(row)


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Counts (runs, arrivals, runs below D, failures, by outcome) and the flight-time and
    minimum-separation distributions [s], [m]."""
    outcomes: dict[str, int] = {}
    for r in rows:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    return {
        "runs": len(rows),
        "arrived": sum(bool(r.get("reached")) for r in rows),
        "below_D": sum(below_d(r) for r in rows),
        "failures": sum(is_failure(r) for r in rows),
        "outcomes": outcomes,
        "flight_time_s": distribution([r.get("flight_time_s") for r in rows]),
        "min_separation_m": distribution([r.get("min_separation_m") for r in rows]),
        "wall_s": distribution([r.get("wall_s") for r in rows]),
    }
