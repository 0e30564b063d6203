"""``python -m smdob.cli``: what the ``smdob`` command runs (the launcher starts its processes
this way).  A process of the run takes the niceness and death signal the launcher gave it
(:mod:`smdob.nodes.spawn`) and starts opening its session (:mod:`.early`)."""

import sys

from ..nodes.spawn import adopt_death_signal, adopt_niceness
from .early import start_session

adopt_niceness()  # the launcher's, before the session's threads start
start_session(sys.argv[1:])
adopt_death_signal()

from .entry import main  # noqa: E402 - after the session has started opening

sys.exit(main())
