"""What a campaign asks for, from command-line flags or a campaign file, and its tasks.

A campaign is the cross product of scenarios, controllers, presets, plants and disturbances.
A family name without a seed (``random-10``) stands for seeds 1..K (``random-10-s1`` ...); any
other name or scenario file is one scenario. Disturbances apply to MuJoCo runs only (the
kinematic plant has none), each flag's values crossed with the others' (``none``: not set).

A campaign file (TOML) has the same fields; ``[[group]]`` tables, each with the same fields
(the top-level ones are their defaults), make a campaign the union of several products::

    scenarios = ["random-5", "paper-3"]   # PATTERN...
    seeds = 20                             # --seeds
    controller = ["distributed", "centralized"]
    preset = ["safe", "paper"]
    plant = ["kinematic", "mujoco"]
    wind = ["none", [3.0, 0.0, 0.0]]       # --wind (also gust_std, mass_scale, motor_lag)
    t_max = 60.0                           # --t-max [s]
    max_n = {centralized = 10, mujoco = 10}  # skip runs with more UAVs (by controller or plant)
    mpc = {w_i = [1.0, 0.7]}               # sweep of MPC parameters (a scenario file per value)
    start_std_m = [0.0, 0.05]              # seeded start perturbation [m] (seeds 1..K each)

A sweep (``mpc``) or a start perturbation writes the scenario of each variant as a file into
the campaign folder's ``scenarios/``, so that ``mjdmpc run`` reproduces the variant.
"""

from __future__ import annotations

import dataclasses
import enum
import itertools
import math
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.parameters import MPCParameters
from mjdmpc import families, presets, scenario
from mjdmpc.experiments.campaign.task import Task, key_of
from mjdmpc.runner import ControllerKind

PLANTS = ("kinematic", "mujoco")
"""Plants a campaign flies (a MAVLink plant is one set of vehicles, not a pool)."""


class CampaignError(ValueError):
    """A bad campaign request: the message names the field and the value."""


@dataclass(frozen=True)
class Group:
    """One cross product of a campaign (each tuple: the values of one axis)."""

    scenarios: tuple[str, ...]
    """Scenario names, families (``random-10``: seeds 1..K) or scenario files."""
    seeds: int = 1
    """K: the seeds of a family without one, and of a start perturbation."""
    controllers: tuple[str, ...] = ("distributed",)
    presets: tuple[str, ...] = (presets.DEFAULT_PRESET,)
    plants: tuple[str, ...] = ("kinematic",)
    wind: tuple[tuple[float, float, float] | None, ...] = (None,)
    """Constant winds, world ENU [m/s] (None: none)."""
    gust_std: tuple[float | None, ...] = (None,)
    """Gust standard deviations [m/s]."""
    mass_scale: tuple[float | None, ...] = (None,)
    motor_lag: tuple[float | None, ...] = (None,)
    """Motor lags [s]."""
    t_max: float = 60.0
    """Simulated time limit of each run [s]."""
    max_n: tuple[tuple[str, int], ...] = ()
    """(controller or plant, N): runs of that controller or plant with more UAVs are skipped."""
    mpc: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    """(MPCParameters field, values): a sweep, crossed with everything else."""
    start_std_m: tuple[float, ...] = (0.0,)
    """Standard deviations of a seeded offset of every start [m] (0: the scenario's starts)."""


@dataclass(frozen=True)
class Campaign:
    """Groups of runs; :func:`tasks` expands them."""

    groups: tuple[Group, ...]
    name: str = "campaign"

    def settings(self) -> dict[str, Any]:
        """The request as JSON-ready values."""
        return {"name": self.name, "groups": [dataclasses.asdict(g) for g in self.groups]}


FIELDS = {
    "scenarios": "PATTERN",
    "seeds": "--seeds",
    "controller": "--controller",
    "preset": "--preset",
    "plant": "--plant",
    "wind": "--wind",
    "gust_std": "--gust-std",
    "mass_scale": "--mass-scale",
    "motor_lag": "--motor-lag",
    "t_max": "--t-max",
    "max_n": "--max-n",
    "mpc": "mpc",
    "start_std_m": "start_std_m",
}
"""Campaign-file keys and the flag each matches."""


def group_from_fields(fields: dict[str, Any], where: str, flags: bool) -> Group:
    """A group from raw values (flags' strings or a file's TOML values).

    Args:
        fields: key -> value or list of values (keys of :data:`FIELDS`).
        where: prefix of error messages (``--``-flags or ``file.toml: group[1]``).
        flags: name fields as flags in errors (else as file keys).
    """

    def name(key: str) -> str:
        return f"{where}{FIELDS[key] if flags else key}"

    def fail(key: str, msg: str) -> CampaignError:
        return CampaignError(f"{name(key)}: {msg}")

    unknown = sorted(set(fields) - set(FIELDS))
    if unknown:
        raise CampaignError(f"{where}{unknown[0]}: unknown field (expected some of {list(FIELDS)})")
    values = {k: _as_list(v) for k, v in fields.items() if v is not None}
    if not values.get("scenarios"):
        raise fail("scenarios", "no scenario: give at least one name, family or .toml file")
    scenarios = tuple(_string(v, lambda m: fail("scenarios", m)) for v in values["scenarios"])
    out: dict[str, Any] = {"scenarios": scenarios}
    if "seeds" in values:
        out["seeds"] = _one_int(values["seeds"], lambda m: fail("seeds", m), minimum=1)
    for key, allowed in (
        ("controller", sorted(k.value for k in ControllerKind)),
        ("preset", sorted(presets.PRESETS)),
        ("plant", list(PLANTS)),
    ):
        if key in values:
            chosen = tuple(_string(v, lambda m, k=key: fail(k, m)) for v in values[key])
            for v in chosen:
                if v not in allowed:
                    raise fail(key, f"unknown value {v!r} (expected one of {', '.join(allowed)})")
            out[key + "s"] = tuple(dict.fromkeys(chosen))
    if "wind" in values:
        out["wind"] = tuple(_wind(v, lambda m: fail("wind", m)) for v in values["wind"])
    for key, positive in (("gust_std", False), ("mass_scale", True), ("motor_lag", False)):
        if key in values:
            out[key] = tuple(
                _optional_number(v, positive, lambda m, k=key: fail(k, m)) for v in values[key]
            )
    if "t_max" in values:
        out["t_max"] = _one_number(values["t_max"], lambda m: fail("t_max", m))
    if "max_n" in values:
        out["max_n"] = _max_n(values["max_n"], lambda m: fail("max_n", m))
    if "mpc" in values:
        out["mpc"] = _mpc_sweep(values["mpc"], lambda m: fail("mpc", m))
    if "start_std_m" in values:
        out["start_std_m"] = tuple(
            _number(v, False, lambda m: fail("start_std_m", m)) for v in values["start_std_m"]
        )
    return Group(**out)


def load_file(path: Path) -> Campaign:
    """A campaign file (TOML): top-level fields, optionally ``[[group]]`` tables."""
    try:
        data = tomllib.loads(path.read_text())
    except OSError as e:
        raise CampaignError(f"{path}: cannot read the campaign file: {e.strerror}") from e
    except tomllib.TOMLDecodeError as e:
        raise CampaignError(f"{path}: not valid TOML: {e}") from e
    groups = data.pop("group", None)
    name = data.pop("name", path.stem)
    if not isinstance(name, str) or not scenario.NAME_PATTERN.fullmatch(name):
        raise CampaignError(f"{path}: name: must be a plain file-name stem, got {name!r}")
    if groups is None:
        return Campaign((group_from_fields(data, f"{path}: ", flags=False),), name)
    if not isinstance(groups, list) or not groups or not all(isinstance(g, dict) for g in groups):
        raise CampaignError(
            f"{path}: group: must be an array of tables ([[group]]), got {groups!r}"
        )
    return Campaign(
        tuple(
            group_from_fields({**data, **g}, f"{path}: group[{i}].", flags=False)
            for i, g in enumerate(groups)
        ),
        name,
    )


def is_campaign_file(path: str) -> bool:
    """Whether ``path`` is a campaign file (a .toml without ``[[agents]]``: not a scenario)."""
    p = Path(path)
    if p.suffix != ".toml" or not p.is_file():
        return False
    try:
        return "agents" not in tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return False


def tasks(campaign: Campaign, folder: Path) -> list[Task]:
    """Every run of the campaign, once each, in a stable order (variants' scenario files are
    written under ``folder/scenarios``).

    Raises:
        CampaignError: a pattern that names no scenario, a variant that does not build.
    """
    out: dict[str, Task] = {}
    for gi, group in enumerate(campaign.groups):
        where = f"group[{gi}]: " if len(campaign.groups) > 1 else ""
        for scn, seed in _scenarios(group, folder, where):
            for controller, preset, plant in itertools.product(
                group.controllers, group.presets, group.plants
            ):
                if _skipped(group, scn.n, controller, plant):
                    continue
                for dist in _disturbance_sets(group, plant):
                    fields = {
                        "controller": controller,
                        "preset": preset,
                        "plant": plant,
                        "t_max": group.t_max,
                        "seed": seed,
                        **dist,
                    }
                    key = key_of(fields, scn)
                    source = scn.source if scn.source not in ("built-in", "generated") else None
                    out.setdefault(
                        key, Task(key=key, scenario=source or scn.name, n=scn.n, **fields)
                    )
    return list(out.values())


def _scenarios(group: Group, folder: Path, where: str) -> Iterable[tuple[scenario.Scenario, int]]:
    """(scenario, seed) of every scenario the group names, variants included."""
    expanded = []
    for pattern in group.scenarios:
        m = families.NAME.match(pattern)
        names = [pattern]
        if m is not None and m.group(1) == "random" and m.group(3) is None:
            names = [f"{pattern}-s{k}" for k in range(1, group.seeds + 1)]
        expanded.append((pattern, names))
    # seed by seed: any prefix of the campaign (one cut short) covers every pattern alike
    for i in range(max(len(names) for _, names in expanded)):
        for pattern, names in expanded:
            if i >= len(names):
                continue
            try:
                base = scenario.load(names[i])
            except (scenario.ScenarioError, OSError) as e:
                raise CampaignError(f"{where}scenarios: {pattern!r}: {e}") from e
            m = families.NAME.match(names[i])
            seed = int(m.group(3) or 0) if m is not None else 0
            yield from _variants(group, base, seed, folder, where)


def _variants(
    group: Group, base: scenario.Scenario, seed: int, folder: Path, where: str
) -> Iterable[tuple[scenario.Scenario, int]]:
    keys = [k for k, _ in group.mpc]
    for combo in itertools.product(*(v for _, v in group.mpc)):
        overrides = dict(zip(keys, combo, strict=True))
        for std in group.start_std_m:
            perturb = [None] if std == 0.0 else list(range(1, group.seeds + 1))
            for k in perturb:
                if not overrides and k is None:
                    yield base, seed
                    continue
                yield _variant(base, overrides, std, k, folder, where), seed or (k or 0)


def _variant(
    base: scenario.Scenario,
    overrides: dict[str, Any],
    std: float,
    k: int | None,
    folder: Path,
    where: str,
) -> scenario.Scenario:
    """The scenario with MPC overrides and starts offset by N(0, std) (seed k, heights kept
    positive), written to ``folder/scenarios/<name>.toml`` and read back from there."""
    name = base.name + "".join(f"-{key}-{value:g}" for key, value in overrides.items())
    starts = base.starts.copy()
    if k is not None:
        starts += np.random.default_rng(k).normal(0.0, std, starts.shape)
        starts[:, 2] = np.abs(starts[:, 2])
        name += f"-start{std * 100:g}cm-s{k}"
    path = folder / "scenarios" / f"{name}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    mpc = {**base.mpc_overrides, **overrides}
    lines = [f'name = "{name}"']
    if mpc:
        lines += ["[mpc]", *(f"{key} = {_toml_value(v)}" for key, v in mpc.items())]
    if base.limit_overrides:
        lines += [
            "[limits]",
            *(f"{k_} = {_toml_value(v)}" for k_, v in base.limit_overrides.items()),
        ]
    for s, g, a in zip(starts, base.goals, base.attitudes, strict=True):
        lines += [
            "[[agents]]",
            f"start = {_toml_value(s)}",
            f"goal = {_toml_value(g)}",
            f"attitude = {_toml_value(a)}",
        ]
    path.write_text("\n".join(lines) + "\n")
    try:
        return scenario.load_file(path)
    except scenario.ScenarioError as e:
        raise CampaignError(f"{where}mpc: {e}") from e


def _toml_value(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return "[" + ", ".join(repr(float(x)) for x in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, enum.Enum):
        return f'"{value.value}"'
    return f'"{value}"'


def _skipped(group: Group, n: int, controller: str, plant: str) -> bool:
    return any(who in (controller, plant) and n > limit for who, limit in group.max_n)


def _disturbance_sets(group: Group, plant: str) -> list[dict[str, Any]]:
    """The disturbance fields of each run on ``plant`` (none for the kinematic plant)."""
    if plant != "mujoco":
        return [{}]
    sets = []
    for wind, gust, mass, lag in itertools.product(
        group.wind, group.gust_std, group.mass_scale, group.motor_lag
    ):
        sets.append({"wind": wind, "gust_std": gust, "mass_scale": mass, "motor_lag": lag})
    return sets


def _as_list(value: Any) -> list[Any]:
    """A field's values: a list as it is (a lone wind vector as one value), else [value]."""
    if isinstance(value, (list, tuple)) and not _is_vector(value):
        return list(value)
    return [value]


def _is_vector(value: Any) -> bool:
    return (
        isinstance(value, (list, tuple))
        and len(value) == 3
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    )


def _string(value: Any, fail) -> str:
    if not isinstance(value, str) or not value:
        raise fail(f"expected a non-empty string, got {value!r}")
    return value.strip()


def _number(value: Any, positive: bool, fail) -> float:
    if isinstance(value, bool):
        raise fail(f"expected a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise fail(f"expected a number, got {value!r}") from None
    if not math.isfinite(x) or (x <= 0 if positive else x < 0):
        raise fail(f"expected a finite number {'> 0' if positive else '>= 0'}, got {value!r}")
    return x


def _optional_number(value: Any, positive: bool, fail) -> float | None:
    return None if value == "none" else _number(value, positive, fail)


def _one_number(values: list[Any], fail) -> float:
    if len(values) != 1:
        raise fail(f"expected one value, got {values!r}")
    return _number(values[0], True, fail)


def _one_int(values: list[Any], fail, minimum: int) -> int:
    if len(values) != 1 or isinstance(values[0], bool):
        raise fail(f"expected one integer, got {values!r}")
    try:
        k = int(values[0])
    except (TypeError, ValueError):
        raise fail(f"expected an integer, got {values[0]!r}") from None
    if k < minimum or str(k) != str(values[0]).strip():
        raise fail(f"expected an integer >= {minimum}, got {values[0]!r}")
    return k


def _wind(value: Any, fail) -> tuple[float, float, float] | None:
    if value == "none":
        return None
    parts = value.split(",") if isinstance(value, str) else value
    if not isinstance(parts, (list, tuple)) or len(parts) != 3:
        raise fail(f"expected three numbers 'x,y,z' or 'none', got {value!r}")
    out = []
    for p in parts:
        try:
            x = float(p)
        except (TypeError, ValueError):
            raise fail(f"expected three numbers 'x,y,z' or 'none', got {value!r}") from None
        if not math.isfinite(x):
            raise fail(f"expected three finite numbers, got {value!r}")
        out.append(x)
    return tuple(out)  # type: ignore[return-value]


def _max_n(values: list[Any], fail) -> tuple[tuple[str, int], ...]:
    """From a table ``{who = N}`` or flags ``WHO=N``."""
    items: list[tuple[Any, Any]] = []
    for v in values:
        if isinstance(v, dict):
            items += list(v.items())
        elif isinstance(v, str) and "=" in v:
            items.append(tuple(v.split("=", 1)))  # type: ignore[arg-type]
        else:
            raise fail(f"expected CONTROLLER=N or PLANT=N, got {v!r}")
    allowed = [k.value for k in ControllerKind] + list(PLANTS)
    out = []
    for who, limit in items:
        if who not in allowed:
            raise fail(
                f"unknown controller or plant {who!r} (expected one of {', '.join(allowed)})"
            )
        out.append((who, _one_int([limit], fail, minimum=1)))
    return tuple(out)


def _mpc_sweep(values: list[Any], fail) -> tuple[tuple[str, tuple[Any, ...]], ...]:
    known = {f.name for f in dataclasses.fields(MPCParameters)}
    out = []
    for table in values:
        if not isinstance(table, dict):
            raise fail(f"expected a table of MPC parameters, got {table!r}")
        for key, v in table.items():
            if key not in known:
                raise fail(f"unknown MPC parameter {key!r} (expected some of {sorted(known)})")
            out.append((key, tuple(v) if isinstance(v, list) else (v,)))
    return tuple(out)
