"""``python -m mjdmpc``: the ``mjdmpc`` command."""

import sys

from mjdmpc.cli import main

sys.exit(main())
