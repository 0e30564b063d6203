"""``python -m smdob.cli``: what the ``smdob`` command runs (the launcher starts its processes
this way).  A process of the run starts with the cyclic garbage collector off, until its start
is over (:func:`smdob.nodes.spawn.collect_again`), takes the niceness and death signal the
launcher gave it (:mod:`smdob.nodes.spawn`) and starts opening its session (:mod:`.early`)."""

import gc
import sys

gc.disable()  # before any import: the collections of a node's start are most of a full heap's

from ..nodes.spawn import adopt_death_signal, adopt_niceness  # noqa: E402
from .args import PROCESS_ROLES  # noqa: E402
from .early import start_session  # noqa: E402

if not sys.argv[1:] or sys.argv[1] not in PROCESS_ROLES:
    gc.enable()  # not a node: the collector as in any other interpreter
adopt_niceness()  # the launcher's, before the session's threads start
start_session(sys.argv[1:])
adopt_death_signal()

from .entry import main  # noqa: E402 - after the session has started opening

sys.exit(main())
