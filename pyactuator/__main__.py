"""``python -m pyactuator COMMAND ...``: the command-line interface."""

import sys

from pyactuator.cli import main

sys.exit(main())
