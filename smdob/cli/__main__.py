"""``python -m smdob.cli``: what the ``smdob`` command runs (the launcher starts its processes
this way).  A process of the run starts opening its session first (:mod:`.early`)."""

import sys

from .early import start_session

start_session(sys.argv[1:])

from .entry import main  # noqa: E402 - after the session has started opening

sys.exit(main())
