"""Zenoh sessions of the plant and the agents, and the key expressions of a run.

Every process is a Zenoh peer (no router) with explicit endpoints and no multicast scouting
nor gossip: it listens on its own endpoint and connects to the ones given, retrying in the
background until they answer. On one machine the endpoints follow from one base port: the
plant listens on ``tcp/HOST:PORT`` and agent i on ``tcp/HOST:PORT+1+i``, and each process
connects to all the others (a full mesh: peers do not forward for each other). Across
machines each process is given its own listen endpoint and the others' (docs/agents.md).

Key expressions, under ``mjdmpc/<run>/``:

- ``agent/<i>/state/<k>``: the plant's state of UAV i at step k (its onboard estimate);
- ``agent/<i>/pred/<k>/<p>``: agent i's prediction of step k, Jacobi round p;
- ``agent/<i>/input/<k>``: agent i's input for step k, with what the step recorded;
- ``agent/<i>/hello``: agent i is up, and which peers it hears;
- ``control``: the plant's start and stop.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass

import zenoh

log = logging.getLogger(__name__)

DEFAULT_PORT = 7447
DEFAULT_HOST = "127.0.0.1"


class EndpointInUse(ValueError):
    """A listen endpoint is taken (another run, another program)."""


class TransportError(RuntimeError):
    """Zenoh refused a session for another reason."""


@dataclass(frozen=True)
class Endpoints:
    """One process's Zenoh endpoints.

    Attributes:
        listen: where it listens, e.g. ``("tcp/127.0.0.1:7447",)``.
        connect: the other processes' endpoints it connects to.
    """

    listen: tuple[str, ...]
    connect: tuple[str, ...]

    def __post_init__(self) -> None:
        for e in self.listen + self.connect:
            if not e.startswith(("tcp/", "udp/", "quic/", "tls/", "unixsock-stream/")):
                raise ValueError(f"zenoh endpoint: expected e.g. tcp/HOST:PORT, got {e!r}")


def plant_endpoint(host: str, port: int) -> str:
    return f"tcp/{host}:{port}"


def agent_endpoint(host: str, port: int, index: int) -> str:
    return f"tcp/{host}:{port + 1 + index}"


def local_mesh(host: str, port: int, n: int, who: int | None) -> Endpoints:
    """The endpoints of the plant (``who`` None) or agent ``who`` in a one-host mesh."""
    everyone = [plant_endpoint(host, port)] + [agent_endpoint(host, port, i) for i in range(n)]
    own = everyone[0 if who is None else who + 1]
    return Endpoints((own,), tuple(e for e in everyone if e != own))


def config(endpoints: Endpoints) -> zenoh.Config:
    """A peer configuration with exactly these endpoints and no scouting of any kind."""
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("listen/endpoints", json.dumps(list(endpoints.listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(endpoints.connect)))
    c.insert_json5("connect/timeout_ms", "-1")  # retry in the background until it answers
    c.insert_json5("connect/exit_on_failure", "false")
    c.insert_json5(
        "connect/retry",
        json.dumps({"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 1.5}),
    )
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    return c


_LOG_INITIALISED = False


def open_session(endpoints: Endpoints) -> zenoh.Session:
    """A Zenoh session on these endpoints.

    Raises:
        EndpointInUse: a listen endpoint is taken.
        TransportError: Zenoh refused the configuration otherwise.
    """
    global _LOG_INITIALISED
    if not _LOG_INITIALISED:
        zenoh.init_log_from_env_or("error")
        _LOG_INITIALISED = True
    try:
        return zenoh.open(config(endpoints))
    except zenoh.ZError as e:
        text = str(e)
        if "in use" in text or "Address already in use" in text:
            raise EndpointInUse(
                f"zenoh endpoint {', '.join(endpoints.listen)} is already in use (another run "
                "or program listens there): choose another with --zenoh-port or --zenoh-listen"
            ) from None
        raise TransportError(f"zenoh session on {endpoints}: {text}") from None


@dataclass(frozen=True)
class Keys:
    """The key expressions of one run (module docstring)."""

    run: str

    def __post_init__(self) -> None:
        if not self.run or any(c in self.run for c in "/*$?#"):
            raise ValueError(f"run name: expected a plain word, got {self.run!r}")

    @property
    def root(self) -> str:
        return f"mjdmpc/{self.run}"

    def state(self, i: int, k: int) -> str:
        return f"{self.root}/agent/{i}/state/{k}"

    def states_of(self, i: int) -> str:
        return f"{self.root}/agent/{i}/state/*"

    def pred(self, i: int, k: int, p: int) -> str:
        return f"{self.root}/agent/{i}/pred/{k}/{p}"

    @property
    def all_preds(self) -> str:
        return f"{self.root}/agent/*/pred/*/*"

    def input(self, i: int, k: int) -> str:
        return f"{self.root}/agent/{i}/input/{k}"

    @property
    def all_inputs(self) -> str:
        return f"{self.root}/agent/*/input/*"

    def hello(self, i: int) -> str:
        return f"{self.root}/agent/{i}/hello"

    @property
    def all_hellos(self) -> str:
        return f"{self.root}/agent/*/hello"

    @property
    def control(self) -> str:
        return f"{self.root}/control"


def agent_of(key: str) -> int:
    """The agent index in a key expression ``mjdmpc/<run>/agent/<i>/...``."""
    parts = key.split("/")
    return int(parts[parts.index("agent") + 1])
