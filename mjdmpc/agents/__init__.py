"""The distributed MPC's agents in processes of their own, exchanging predictions over Zenoh.

``transport`` (Zenoh sessions and key expressions), ``codec`` (what goes on the wire),
``faults`` (seeded loss, delay, a dropped agent), ``stale`` (what an agent does with old news),
``mailbox`` (an agent's received messages), ``jacobi`` (one agent's iteration), ``node`` (the
agent process), ``launch`` (starting and ending agent processes), ``proxy`` (the plant-side
controller), ``records`` and ``plots`` (what a run records), ``cli`` (the flags and the
``mjdmpc agent`` command). docs/agents.md describes the whole.
"""
