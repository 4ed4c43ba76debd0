"""``python -m anc_audio`` is the same as the ``anc-audio`` command."""

import sys

from .cli import main

if __name__ == "__main__":  # (a worker process imports this module again: it must not run the command)
    sys.exit(main())
