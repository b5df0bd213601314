"""``python -m granchute``: the same as the ``granchute`` command."""

import sys

from granchute.cli import main

if __name__ == "__main__":
    sys.exit(main())
