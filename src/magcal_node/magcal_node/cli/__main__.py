"""Allow ``python -m magcal_node.cli``."""

import sys

from . import main

sys.exit(main())
