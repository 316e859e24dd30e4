"""Built-in vehicles by name, and the vehicle a name or a path stands for.

``quadrotor`` (the default), ``hexarotor`` and ``nanoquad`` are MJCFs in ``models/``; any other
argument is read as the path of a multirotor MJCF (e.g. one of MuJoCo Menagerie's). A vehicle's
loop gains are derived from its model (:mod:`controllers.vehicle.tuning`) unless its entry
carries an explicit tuning.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from controllers.vehicle.velocity_loops import VelocityLoopGains
from mjdmpc.sim.scene import MODEL_DIR, MODEL_PATH, VehicleFileError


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
