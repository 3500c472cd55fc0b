"""``python -m torchphong``: the same command line as ``torchphong``."""

import sys

from .cli import main

sys.exit(main())
