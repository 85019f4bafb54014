"""``python -m scanbot.cli``."""

import sys

from scanbot.cli import main

sys.exit(main())
