"""Built-in vehicles by name, and the vehicle a name or a path stands for.

``quadrotor`` (the default), ``hexarotor`` and ``nanoquad`` are MJCFs in ``models/``; any other
argument is read as the path of a multirotor MJCF (e.g. one of MuJoCo Menagerie's). A vehicle's
loop gains are derived from its model (:mod:`controllers.vehicle.tuning`) unless its entry
carries an explicit tuning.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from controllers.parameters import VehicleLimits
from controllers.vehicle.model import UnflyableModelError, VehicleModel
from controllers.vehicle.tuning import Tuning, derive_gains
from controllers.vehicle.velocity_loops import LoopRates, VelocityLoopGains
from mjdmpc.sim import vehicle_limits
from mjdmpc.sim.scene import MODEL_DIR, MODEL_PATH, VehicleFileError, compile_vehicle


@dataclass(frozen=True)
class VehicleEntry:
    """One vehicle the testbed can fly."""

    name: str
    """Its name (a built-in's key, or the file's stem)."""
    path: Path
    """Its MJCF."""
    summary: str
    """One line for ``mjdmpc vehicles``."""
    gains: VelocityLoopGains | None = None
    """Explicit loop tuning; None derives the gains from the model."""


BUILTIN = {
    "quadrotor": VehicleEntry(
        "quadrotor",
        MODEL_PATH,
        "X quadrotor, 1.2 kg, four thrust sites (the default; the paper's MuJoCo results)",
        VelocityLoopGains(),
    ),
    "hexarotor": VehicleEntry(
        "hexarotor", MODEL_DIR / "hexarotor.xml", "flat hexarotor, 2.0 kg, six thrust sites"
    ),
    "nanoquad": VehicleEntry(
        "nanoquad",
        MODEL_DIR / "nanoquad.xml",
        "nano-quadrotor, 30 g, one wrench site (thrust and three moments)",
    ),
}
"""The built-in vehicles by name. The quadrotor keeps its tuning as explicit gains; they equal
the ones derived from its model (tests/test_vehicles.py checks it)."""

DEFAULT_VEHICLE = "quadrotor"


def resolve(name_or_path: str | Path | None) -> VehicleEntry:
    """The built-in vehicle of that name, or the MJCF at that path (None: the default).

    Raises:
        VehicleFileError: neither a built-in name nor an existing file.
    """
    if name_or_path is None:
        return BUILTIN[DEFAULT_VEHICLE]
    key = str(name_or_path)
    if key in BUILTIN:
        return BUILTIN[key]
    path = Path(key).expanduser()
    if path.resolve() in {e.path.resolve() for e in BUILTIN.values()}:
        return next(e for e in BUILTIN.values() if e.path.resolve() == path.resolve())
    if not path.is_file():
        raise VehicleFileError(
            f"unknown vehicle {key!r}: not a built-in ({', '.join(BUILTIN)}) nor an MJCF file"
        )
    return VehicleEntry(path.stem, path.resolve(), f"MJCF {path}")


def fleet(vehicle: str | Path | Sequence[str | Path] | None, n: int) -> list[VehicleEntry]:
    """One entry per UAV: ``vehicle`` for all, or one per UAV (None: the default).

    Raises:
        VehicleFileError: an unknown name or a missing file.
        ValueError: a sequence whose length is not ``n``.
    """
    if vehicle is None or isinstance(vehicle, str | Path):
        return [resolve(vehicle)] * n
    entries = [resolve(v) for v in vehicle]
    if len(entries) != n:
        raise ValueError(f"need one vehicle per UAV ({n}), got {len(entries)}")
    return entries


def tuning_of(entry: VehicleEntry, rates: LoopRates | None = None) -> tuple[VehicleModel, Tuning]:
    """The vehicle's nominal model and its derived tuning, with the entry's explicit gains in
    place of the derived ones where it has them.

    Raises:
        VehicleFileError, UnflyableModelError: a model that cannot be read or cannot fly (the
            message starts with the file's name).
    """
    model, body = compile_vehicle(entry.path)
    try:
        vehicle = VehicleModel.from_mujoco(model, model.body(body).name)
    except UnflyableModelError as e:
        raise UnflyableModelError(f"{entry.path.name}: {e}") from None
    tuning = derive_gains(vehicle, rates)
    if entry.gains is not None:
        tuning = dataclasses.replace(tuning, gains=entry.gains)
    return vehicle, tuning


C_D_REF = 0.25
"""Still-air drag coefficient of the reference vehicle (``Disturbances.c_d``'s default, N s/m)."""
M_REF = 1.2
"""Mass of the reference vehicle (kg); other vehicles' drag scales with their mass."""


def capabilities(
    entries: Sequence[VehicleEntry], c_d_ref: float = C_D_REF, m_ref: float = M_REF
) -> list[vehicle_limits.Capability]:
    """What each distinct vehicle of ``entries`` follows behind its loops (100 Hz), with the
    still-air drag ``c_d_ref`` of an ``m_ref`` vehicle scaled by its mass."""
    out = []
    for entry in {e.path: e for e in entries}.values():
        vehicle, tuning = tuning_of(entry)
        c_d = c_d_ref * vehicle.m / m_ref
        out.append(vehicle_limits.capability(entry.name, tuning, vehicle.m, vehicle.g, c_d))
    return out


def limits_for(entries: Sequence[VehicleEntry], limits: VehicleLimits, T_c: float) -> VehicleLimits:
    """``limits`` lowered to what every vehicle of the fleet can follow (``--limits
    from-vehicle``; :func:`mjdmpc.sim.vehicle_limits.derive`)."""
    return vehicle_limits.derive(limits, T_c, capabilities(entries))
