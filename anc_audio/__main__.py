"""``python -m anc_audio`` is the same as the ``anc-audio`` command."""

import sys

from .cli import main

sys.exit(main())
