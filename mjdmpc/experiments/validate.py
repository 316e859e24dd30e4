"""``mjdmpc validate``: the same scenario on several plants, metrics side by side."""

from __future__ import annotations

ROWS = (
    ("reached", "reached", "{}"),
    ("flight time [s]", "flight_time_s", "{:.2f}"),
    ("settle time [s]", "settle_time_s", "{:.2f}"),
    ("overshoot [m]", "overshoot_m", "{:.2f}"),
    ("min separation [m]", "min_separation_m", "{:.3f}"),
    ("solver failures", "solver_failures", "{}"),
    ("bound violations", "bound_violations", "{}"),
    ("MPC step median [ms]", ("step_time_s", "median"), "{:.1f}", 1e3),
)
PLANT_ROWS = (
    ("velocity error RMS [m/s]", "v_err_rms_mps", "{:.3f}"),
    ("velocity error max [m/s]", "v_err_max_mps", "{:.3f}"),
    ("max tilt [deg]", "tilt_max_deg", "{:.1f}"),
    ("actuator saturation [s]", "saturation_time_s", "{:.2f}"),
    ("UAV-UAV contact", "uav_collision", "{}"),
    ("plant real-time factor", "real_time_factor", "{:.0f}"),
)


def _get(row: dict, key: str | tuple[str, str]) -> object:
    if isinstance(key, tuple):
        inner = row.get(key[0]) or {}
        return inner.get(key[1])
    return row.get(key)


def _cell(value: object, fmt: str, scale: float = 1.0) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        value = value * scale
    return fmt.format(value)


def format_side_by_side(rows: list[dict]) -> str:
    """A table: one column per run (``row['label']``), one line per metric."""
    width = max(14, *(len(r["label"]) for r in rows))
    lines = [f"{'':26}" + "".join(f"{r['label']:>{width + 2}}" for r in rows)]
    for spec in ROWS:
        name, key, fmt, *scale = spec
        cells = [_cell(_get(r, key), fmt, *scale) for r in rows]
        lines.append(f"{name:26}" + "".join(f"{c:>{width + 2}}" for c in cells))
    for name, key, fmt in PLANT_ROWS:
        cells = [_cell(r["plant_summary"].get(key), fmt) for r in rows]
        lines.append(f"{name:26}" + "".join(f"{c:>{width + 2}}" for c in cells))
    return "\n".join(lines)
