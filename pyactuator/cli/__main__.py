"""``python -m pyactuator.cli COMMAND ...``: same as ``python -m pyactuator``."""

import sys

from pyactuator.cli import main

sys.exit(main())
