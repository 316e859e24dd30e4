"""Who may fly a simulated vehicle: MAVLink sources (system, component) and the allow-list.

A vehicle in PX4 mode takes setpoints and flight commands only from its controller (the source
that armed it or took it into offboard, until it disarms) or from sources on the allow-list
given with ``mjdmpc sitl --accept SYSID[:COMPID],...``; see :mod:`mjdmpc.mavlink.commander`.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["AcceptEntry", "Source", "parse_accept"]


@dataclass(frozen=True, order=True)
class Source:
    """The sender of a message: its system id and component id (1..255 each)."""

    system: int
    component: int

    def __post_init__(self) -> None:
        for name in ("system", "component"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
                raise ValueError(f"Source.{name} must be an int in 0..255, got {value!r}")

    def __str__(self) -> str:
        return f"{self.system}:{self.component}"


@dataclass(frozen=True)
class AcceptEntry:
    """One allow-list entry: a system id and, optionally, one of its components."""

    system: int
    component: int | None = None
    """None: every component of the system."""

    def matches(self, source: Source) -> bool:
        """Whether ``source`` is this entry's system (and component, if given)."""
        return source.system == self.system and self.component in (None, source.component)


def parse_accept(text: str) -> tuple[AcceptEntry, ...]:
    """Parse ``"SYSID[:COMPID],..."`` (e.g. ``"245:190,1"``) into allow-list entries.

    Raises:
        ValueError: An entry is not ``SYSID`` or ``SYSID:COMPID`` with ids in 1..255.
    """
    entries = []
    for item in text.split(","):
        parts = item.strip().split(":")
        try:
            numbers = [int(part) for part in parts]
        except ValueError:
            numbers = []
        if not 1 <= len(numbers) <= 2 or not all(1 <= n <= 255 for n in numbers):
            raise ValueError(
                f"accept entry {item.strip()!r} must be SYSID or SYSID:COMPID with ids in 1..255"
            )
        entries.append(AcceptEntry(numbers[0], numbers[1] if len(numbers) == 2 else None))
    return tuple(entries)
