"""``python -m catpose.cli`` (needed by torchrun)."""

import sys

from catpose.cli import main

sys.exit(main())
