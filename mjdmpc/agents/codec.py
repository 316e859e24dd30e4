"""What crosses the wire: JSON objects, arrays as lists (floats round-trip exactly).

Every payload is one UTF-8 JSON object; arrays are nested lists of float64 values, which
Python's JSON writes and reads without loss, so a run over Zenoh computes with exactly the
numbers an in-process run would.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np


class CodecError(ValueError):
    """A payload that is not what its key expression promises."""


def encode(obj: dict[str, Any]) -> bytes:
    """Bytes of ``obj``; numpy arrays and scalars become lists and numbers."""
    return json.dumps(obj, default=_plain, separators=(",", ":")).encode()


def decode(payload: bytes) -> dict[str, Any]:
    """The object of :func:`encode`; raises :class:`CodecError` for anything else."""
    try:
        obj = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CodecError(f"payload is not JSON: {e}") from None
    if not isinstance(obj, dict):
        raise CodecError(f"payload is a JSON {type(obj).__name__}, expected an object")
    return obj


def _plain(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"cannot encode {type(x).__name__}")


@dataclass(frozen=True)
class Prediction:
    """One agent's message of one Jacobi round (the paper's X_j^P plus what the round needs).

    Attributes:
        sender: the agent's index.
        step: the control step k it belongs to (its positions start at t_k + T_c).
        round: the iteration P (0: the positions predicted by holding the previous input).
        positions: (H, 3) predicted positions X_1 .. X_H, ENU [m].
        K: the sender's K_i after this round (the convergence measure).
        final: True for the sender's last message of the step (its committed plan).
        beacon: True when the vehicle's failsafe sends it (its agent is gone).
    """

    sender: int
    step: int
    round: int
    positions: np.ndarray
    K: float
    final: bool
    beacon: bool = False

    def to_bytes(self) -> bytes:
        return encode(
            {
                "sender": self.sender,
                "step": self.step,
                "round": self.round,
                "positions": self.positions,
                "K": self.K,
                "final": self.final,
                "beacon": self.beacon,
            }
        )

    @classmethod
    def from_bytes(cls, payload: bytes) -> Prediction:
        d = decode(payload)
        try:
            positions = np.asarray(d["positions"], dtype=float)
            if positions.ndim != 2 or positions.shape[1] != 3:
                raise CodecError(f"positions: expected (H, 3), got {positions.shape}")
            return cls(
                int(d["sender"]),
                int(d["step"]),
                int(d["round"]),
                positions,
                float(d["K"]),
                bool(d["final"]),
                bool(d.get("beacon", False)),
            )
        except (KeyError, TypeError) as e:
            raise CodecError(f"prediction payload: missing or bad field {e}") from None
