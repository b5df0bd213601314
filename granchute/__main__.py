"""``python -m granchute``: the same as the ``granchute`` command."""

import sys

from granchute.cli import main

sys.exit(main())
