"""Generate the vehicles' visual meshes: ``python -m mjdmpc.sim.meshes [--out DIR]``.

The meshes are visual only (the MJCFs in ``models/`` give them no mass and no contacts); every
physical value stays in the MJCF. ``models/hexarotor.xml`` and ``models/nanoquad.xml`` use the
quadrotor's meshes through their ``<mesh scale>``. Each mesh is written in its own frame, in
metres, as a binary STL, and placed by the geom that uses it.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

logger = logging.getLogger(__name__)

MESH_DIR = Path(__file__).resolve().parents[2] / "models" / "meshes"
"""Where ``models/quadrotor.xml`` looks for its meshes (its ``meshdir``)."""


@dataclass(frozen=True)
class MeshDimensions:
    """Sizes of the visual meshes; they match the collision geoms of ``models/quadrotor.xml``."""

    body_semi_axes: tuple[float, float, float] = (0.095, 0.065, 0.04)
    """Semi-axes of the ellipsoidal fuselage along its x, y, z (m)."""
    arm_radius: float = 0.009
    """Radius of an arm tube (m)."""
    arm_length: float = 0.17
    """Length of an arm tube, body centre to rotor axis (m); the mesh lies along its x axis."""
    rotor_radius: float = 0.1
    """Radius of the rotor disc swept by the propeller (m)."""
    hub_radius: float = 0.012
    """Radius of the hole left for the motor bell in the rotor disc (m)."""
    rotor_thickness: float = 0.003
    """Thickness of the rotor disc (m); its axis is the mesh's z axis."""
    sections: int = 48
    """Facets around each tube and disc."""

    def __post_init__(self) -> None:
        for name in ("arm_radius", "arm_length", "rotor_radius", "hub_radius", "rotor_thickness"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if min(self.body_semi_axes) <= 0.0:
            raise ValueError(f"body_semi_axes must be positive, got {self.body_semi_axes}")
        if self.hub_radius >= self.rotor_radius:
            raise ValueError(
                f"hub_radius must be below rotor_radius={self.rotor_radius}, got {self.hub_radius}"
            )
        if self.sections < 8:
            raise ValueError(f"sections must be at least 8, got {self.sections}")


def body_mesh(dims: MeshDimensions) -> trimesh.Trimesh:
    """Ellipsoidal fuselage centred on the body origin."""
    mesh = trimesh.creation.icosphere(subdivisions=3)
    mesh.apply_scale(np.asarray(dims.body_semi_axes))
    return mesh


def arm_mesh(dims: MeshDimensions) -> trimesh.Trimesh:
    """Arm tube along x, centred on the origin."""
    mesh = trimesh.creation.cylinder(
        radius=dims.arm_radius, height=dims.arm_length, sections=dims.sections
    )
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2.0, [0.0, 1.0, 0.0]))
    return mesh


def rotor_mesh(dims: MeshDimensions) -> trimesh.Trimesh:
    """Rotor disc (an annulus around the motor bell), axis along z, centred on the origin."""
    return trimesh.creation.annulus(
        r_min=dims.hub_radius,
        r_max=dims.rotor_radius,
        height=dims.rotor_thickness,
        sections=dims.sections,
    )


def write_meshes(out_dir: Path = MESH_DIR, dims: MeshDimensions | None = None) -> dict[str, Path]:
    """Write ``body.stl``, ``arm.stl`` and ``rotor.stl`` under ``out_dir``.

    Returns:
        The written files by mesh name.
    """
    dims = MeshDimensions() if dims is None else dims
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {}
    for name, make in (("body", body_mesh), ("arm", arm_mesh), ("rotor", rotor_mesh)):
        mesh = make(dims)
        if not mesh.is_watertight:
            raise RuntimeError(f"generated {name} mesh is not watertight")
        path = out_dir / f"{name}.stl"
        mesh.export(path, file_type="stl")
        logger.info("wrote %s (%d faces, %d bytes)", path, len(mesh.faces), path.stat().st_size)
        written[name] = path
    return written


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=MESH_DIR, help="output folder")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    write_meshes(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
