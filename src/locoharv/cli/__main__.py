"""``python -m locoharv.cli``: the ``locoharv`` command."""

import sys

from locoharv.cli.app import main

if __name__ == "__main__":
    sys.exit(main())
