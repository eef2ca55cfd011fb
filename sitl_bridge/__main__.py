"""``python -m sitl_bridge`` is the ``sitl-bridge`` command."""

import sys

from sitl_bridge.cli import main

sys.exit(main())
