"""``python -m hsc_cosim.cli``: the command line."""

import sys

from hsc_cosim.cli import main

if __name__ == "__main__":
    sys.exit(main())
