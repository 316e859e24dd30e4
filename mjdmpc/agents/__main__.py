"""``python -m mjdmpc.agents SCENARIO --id I ...``: one agent (``mjdmpc agent``)."""

import sys

from mjdmpc.agents.cli import main

sys.exit(main())
