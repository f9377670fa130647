"""``python -m droopdesign``."""

import sys

from droopdesign.cli.main import main

sys.exit(main())
