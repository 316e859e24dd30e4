"""``mjdmpc campaign``: many seeded runs from one command, on a local process pool or on Ray.

``spec`` (what a campaign asks for, from flags or a TOML file, expanded into tasks), ``task``
(one run: its key, the command that reproduces it, the function a worker calls), ``store``
(``results.jsonl``, appended as runs finish: what makes a campaign resumable), ``engines`` (the
local pool and Ray), ``summary`` (the distributions), ``report`` (report.md and its plots),
``values`` (checks of raw field values), ``command`` (the subcommand).
"""
