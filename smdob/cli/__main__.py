"""``python -m smdob.cli``: what the ``smdob`` command runs (the launcher starts its processes
this way)."""

import sys

from .entry import main

sys.exit(main())
