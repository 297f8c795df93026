"""``python -m navctl.controller.commands``: the console script (``navctl``)."""

import sys

from navctl.controller.commands.entry import main

sys.exit(main())
