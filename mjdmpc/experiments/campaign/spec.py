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
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mjdmpc import families, presets, scenario
from mjdmpc.experiments.campaign import values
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
    raw = {k: values.as_list(v) for k, v in fields.items() if v is not None}
    if not raw.get("scenarios"):
        raise fail("scenarios", "no scenario: give at least one name, family or .toml file")
    scenarios = tuple(values.string(v, lambda m: fail("scenarios", m)) for v in raw["scenarios"])
    out: dict[str, Any] = {"scenarios": scenarios}
    if "seeds" in raw:
        out["seeds"] = values.one_int(raw["seeds"], lambda m: fail("seeds", m), minimum=1)
    for key, allowed in (
        ("controller", sorted(k.value for k in ControllerKind)),
        ("preset", sorted(presets.PRESETS)),
        ("plant", list(PLANTS)),
    ):
        if key in raw:
            chosen = tuple(values.string(v, lambda m, k=key: fail(k, m)) for v in raw[key])
            for v in chosen:
                if v not in allowed:
                    raise fail(key, f"unknown value {v!r} (expected one of {', '.join(allowed)})")
            out[key + "s"] = tuple(dict.fromkeys(chosen))
    if "wind" in raw:
        out["wind"] = tuple(values.wind(v, lambda m: fail("wind", m)) for v in raw["wind"])
    for key, positive in (("gust_std", False), ("mass_scale", True), ("motor_lag", False)):
        if key in raw:
            out[key] = tuple(
                values.optional_number(v, positive, lambda m, k=key: fail(k, m)) for v in raw[key]
            )
    if "t_max" in raw:
        out["t_max"] = values.one_number(raw["t_max"], lambda m: fail("t_max", m))
    if "max_n" in raw:
        out["max_n"] = values.max_n(
            raw["max_n"],
            lambda m: fail("max_n", m),
            [k.value for k in ControllerKind] + list(PLANTS),
        )
    if "mpc" in raw:
        out["mpc"] = values.mpc_sweep(raw["mpc"], lambda m: fail("mpc", m))
    if "start_std_m" in raw:
        out["start_std_m"] = tuple(
            values.number(v, False, lambda m: fail("start_std_m", m)) for v in raw["start_std_m"]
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
