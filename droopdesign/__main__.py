"""``python -m droopdesign``."""

import signal
import sys

signal.signal(signal.SIGTERM, signal.default_int_handler)  # until the CLI installs its own
try:
    from droopdesign.cli.main import main
except KeyboardInterrupt:  # interrupted while importing: one line, no traceback
    print("droopdesign: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
