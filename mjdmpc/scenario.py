"""Scenarios: who starts where and flies to where, built in or read from a TOML file.

A scenario file::

    name = "crossing"              # optional, defaults to the file's stem
    vehicle = "hexarotor"          # optional MuJoCo vehicle of every UAV: a built-in name
                                   # (`mjdmpc vehicles`) or an MJCF path (relative to this file)
    [mpc]                          # optional overrides of controllers.parameters.MPCParameters
    N_p = 5
    [limits]                       # optional overrides of controllers.parameters.VehicleLimits
    v_max = 2.0
    [[agents]]                     # one table per UAV, at least one
    start = [0.0, 0.0, 0.0]        # ENU [m]
    goal = [20.0, 20.0, 20.0]      # ENU [m]
    attitude = [0.0, 0.0, 0.0]     # optional initial [phi, theta, psi] [rad]
    vehicle = "nanoquad"           # optional, this UAV's vehicle (a mixed fleet)

Overrides apply on top of the preset chosen on the command line; ``--vehicle`` on the command
line overrides the file's vehicles.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controllers.parameters import MPCParameters, RateReading, VehicleLimits


class ScenarioError(ValueError):
    """A scenario (file) is malformed; the message names the file, the field and the value."""


COORDINATE_LIMIT_M = 1e5
"""Largest |coordinate| of a start or goal [m]: 100 km, far beyond any flight of a testbed."""

NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
"""A scenario name is a plain file-name stem: it names the run's files in the output folder."""


PAPER_STARTS = np.array([[0, 0, 0], [20, 0, 0], [20, 20, 0], [0, 20, 0], [10, 10, 0]], float)
"""Origins of the paper's five UAVs (Section IV), ENU [m]."""
PAPER_GOALS = np.array([[20, 20, 20], [0, 20, 20], [0, 0, 20], [20, 0, 20], [10, 10, 20]], float)
"""Destinations; UAV 4's is [20, 0, 20] (the text's [20, 20, 0] is a typo, docs/paper.md)."""


@dataclass(frozen=True)
class Scenario:
    """A team of n UAVs with starts, goals and initial attitudes.

    Attributes:
        name: the scenario's name.
        starts: (n, 3) start positions, ENU [m].
        goals: (n, 3) destinations, ENU [m].
        attitudes: (n, 3) initial [phi, theta, psi] [rad].
        mpc_overrides: MPCParameters fields to override on top of the preset.
        limit_overrides: VehicleLimits fields to override on top of the preset.
        source: the file it was read from, or "built-in".
        vehicles: the MuJoCo vehicle of each UAV (built-in names or MJCF paths), or () for
            the default.
    """

    name: str
    starts: np.ndarray
    goals: np.ndarray
    attitudes: np.ndarray
    mpc_overrides: dict[str, Any] = field(default_factory=dict)
    limit_overrides: dict[str, Any] = field(default_factory=dict)
    source: str = "built-in"
    vehicles: tuple[str, ...] = ()

    @property
    def n(self) -> int:
        return len(self.starts)

    def initial_state(self) -> np.ndarray:
        """(n, 6) initial states [x, y, z, phi, theta, psi]."""
        return np.hstack([self.starts, self.attitudes])

    def apply(
        self, params: MPCParameters, limits: VehicleLimits
    ) -> tuple[MPCParameters, VehicleLimits]:
        """The preset's parameters with this scenario's overrides."""
        return (
            dataclasses.replace(params, **self.mpc_overrides),
            dataclasses.replace(limits, **self.limit_overrides),
        )


def paper_scenario(n: int) -> Scenario:
    """The paper's n-UAV case (UAVs 1..n of Section IV), 2 <= n <= 5."""
    if not 2 <= n <= 5:
        raise ScenarioError(f"the paper has 2- to 5-UAV cases, got n = {n!r}")
    return Scenario(f"paper-{n}", PAPER_STARTS[:n].copy(), PAPER_GOALS[:n].copy(), np.zeros((n, 3)))


BUILTINS = {
    f"paper-{n}": f"the paper's {n}-UAV case (UAVs 1..{n} of Section IV)" for n in range(2, 6)
}
"""Built-in scenario names and what they are."""


def load(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name, or a scenario file (TOML)."""
    key = str(name_or_path)
    if key in BUILTINS:
        return paper_scenario(int(key.split("-")[1]))
    from mjdmpc import families  # families imports this module

    generated = families.generate(key)
    if generated is not None:
        return generated
    path = Path(name_or_path)
    if path.suffix != ".toml" and not path.exists():
        raise ScenarioError(
            f"unknown scenario {key!r}: not a built-in ({', '.join(BUILTINS)}), a generated "
            "family (swap-N, grid-N, random-N[-sSEED]) nor a .toml file"
        )
    return load_file(path)


_TOP_KEYS = {"name", "mpc", "limits", "agents", "vehicle"}
_AGENT_KEYS = {"start", "goal", "attitude", "vehicle"}


def load_file(path: str | Path) -> Scenario:
    """Reads and checks a scenario file.

    Raises:
        ScenarioError: naming the file, the field and the value, for any malformation.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read the scenario file: {e.strerror}") from e
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path}: not valid TOML: {e}") from e

    def fail(where: str, msg: str) -> ScenarioError:
        return ScenarioError(f"{path}: {where}: {msg}")

    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise fail(unknown[0], f"unknown key (expected some of {sorted(_TOP_KEYS)})")
    name = data.get("name", _stem_name(path))
    if not isinstance(name, str) or not name:
        raise fail("name", f"must be a non-empty string, got {name!r}")
    if not NAME_PATTERN.fullmatch(name) or len(name) > 100:
        raise fail(
            "name",
            "must be a plain file-name stem (letters, digits, '.', '_', '-', at most 100, "
            f"not starting with '.' or '-'): it names the run's files; got {name!r}",
        )
    agents = data.get("agents")
    if agents is None:
        raise fail("agents", "no agents: give at least one [[agents]] table")
    if not isinstance(agents, list) or not all(isinstance(a, dict) for a in agents):
        raise fail("agents", f"must be an array of tables ([[agents]]), got {agents!r}")
    if not agents:
        raise fail("agents", "no agents: give at least one [[agents]] table")
    fleet_vehicle = _vehicle(data, "vehicle", path, fail)
    starts, goals, attitudes, vehicles = [], [], [], []
    for i, agent in enumerate(agents):
        where = f"agents[{i}]"
        unknown = sorted(set(agent) - _AGENT_KEYS)
        if unknown:
            raise fail(f"{where}.{unknown[0]}", f"unknown key (expected {sorted(_AGENT_KEYS)})")
        for key in ("start", "goal"):
            if key not in agent:
                raise fail(f"{where}.{key}", "missing")
        starts.append(_position(agent["start"], f"{where}.start", fail))
        goals.append(_position(agent["goal"], f"{where}.goal", fail))
        attitudes.append(_vector(agent.get("attitude", [0.0, 0.0, 0.0]), f"{where}.attitude", fail))
        vehicles.append(_vehicle(agent, f"{where}.vehicle", path, fail) or fleet_vehicle)
    mpc = _overrides(data.get("mpc", {}), "mpc", MPCParameters, fail)
    limits = _overrides(data.get("limits", {}), "limits", VehicleLimits, fail)
    for section, cls, values in (("mpc", MPCParameters, mpc), ("limits", VehicleLimits, limits)):
        try:
            cls(**values)
        except ValueError as e:
            raise fail(section, str(e)) from e
    scenario = Scenario(
        name,
        np.array(starts),
        np.array(goals),
        np.array(attitudes),
        mpc,
        limits,
        str(path),
        tuple(v or "quadrotor" for v in vehicles) if any(vehicles) else (),
    )
    for i, att in enumerate(scenario.attitudes):
        if abs(math.cos(att[1])) < 1e-3:
            raise fail(
                f"agents[{i}].attitude",
                f"pitch {att[1]!r} rad is at the Euler singularity (+-90 deg)",
            )
    d_min = mpc.get("D", MPCParameters.D)
    for i, j in itertools.combinations(range(scenario.n), 2):
        d = float(np.linalg.norm(scenario.starts[i] - scenario.starts[j]))
        if d < d_min:
            raise fail(
                f"agents[{j}].start",
                f"{scenario.starts[j].tolist()} is {d:.3g} m from agents[{i}].start "
                f"{scenario.starts[i].tolist()}, closer than D = {d_min} m",
            )
    return scenario


def _vehicle(table: dict, where: str, path: Path, fail: Any) -> str | None:
    """A ``vehicle`` key: a built-in name, or an MJCF path made absolute against the file's
    folder; None when absent."""
    key = where.rpartition(".")[2]
    if key not in table:
        return None
    value = table[key]
    if not isinstance(value, str) or not value:
        raise fail(where, f"must be a built-in vehicle name or an MJCF path, got {value!r}")
    from mjdmpc.sim import vehicles  # the MuJoCo side is imported only when a file names one

    if value in vehicles.BUILTIN:
        return value
    candidate = Path(value).expanduser()
    if not candidate.is_absolute():
        candidate = path.parent / candidate
    if not candidate.is_file():
        raise fail(
            where,
            f"{value!r} is not a built-in vehicle ({', '.join(vehicles.BUILTIN)}) nor an MJCF "
            f"file (looked for {candidate})",
        )
    return str(candidate.resolve())


def _vector(value: Any, where: str, fail: Any) -> list[float]:
    if not isinstance(value, list) or len(value) != 3:
        raise fail(where, f"must be a list of 3 numbers, got {value!r}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise fail(where, f"must be a list of 3 numbers, got {value!r}")
        if not math.isfinite(v):
            raise fail(where, f"must be finite, got {value!r}")
    return [float(v) for v in value]


def _stem_name(path: Path) -> str:
    """The file's stem made a plain name (other characters become '-')."""
    name = re.sub(r"[^A-Za-z0-9._-]", "-", path.stem).lstrip(".-")[:100]
    return name or "scenario"


def _position(value: Any, where: str, fail: Any) -> list[float]:
    v = _vector(value, where, fail)
    if max(abs(x) for x in v) > COORDINATE_LIMIT_M:
        raise fail(where, f"coordinates must lie within +-{COORDINATE_LIMIT_M:g} m, got {value!r}")
    return v


def _overrides(section: Any, where: str, cls: type, fail: Any) -> dict[str, Any]:
    if not isinstance(section, dict):
        raise fail(where, f"must be a table, got {section!r}")
    known = {f.name: f for f in dataclasses.fields(cls)}
    out = {}
    for key, value in section.items():
        if key not in known:
            raise fail(f"{where}.{key}", f"unknown parameter (expected some of {sorted(known)})")
        default = getattr(cls, key)
        if isinstance(default, RateReading):
            try:
                value = RateReading(value)
            except ValueError as e:
                raise fail(
                    f"{where}.{key}",
                    f"must be one of {[r.value for r in RateReading]}, got {value!r}",
                ) from e
        elif isinstance(default, int) and not isinstance(default, bool):
            if isinstance(value, bool) or not isinstance(value, int):
                raise fail(f"{where}.{key}", f"must be an integer, got {value!r}")
        elif isinstance(default, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise fail(f"{where}.{key}", f"must be a number, got {value!r}")
            if not math.isfinite(value):
                raise fail(f"{where}.{key}", f"must be finite, got {value!r}")
            value = float(value)
        out[key] = value
    return out
