"""``python -m smdob.cli``: what the ``smdob`` command runs (the launcher starts its processes
this way).  A process of the run takes the niceness and death signal the launcher gave it
(:func:`smdob.nodes.spawn.adopt_launcher`), then starts opening its session (:mod:`.early`)."""

import sys

from ..nodes.spawn import adopt_launcher
from .early import start_session

adopt_launcher()  # the launcher's niceness and death signal, before the session's threads start
start_session(sys.argv[1:])

from .entry import main  # noqa: E402 - after the session has started opening

sys.exit(main())
