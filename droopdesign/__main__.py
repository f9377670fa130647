"""``python -m droopdesign``."""

import sys

try:
    from droopdesign.cli.main import main
except KeyboardInterrupt:  # interrupted while importing: one line, no traceback
    print("droopdesign: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
