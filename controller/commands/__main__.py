"""``python -m controller.commands``: the console script (``navctl``)."""

import sys

from controller.commands.entry import main

sys.exit(main())
