"""``smdob sim`` with an impaired network, in virtual time.

Every receiving link of a run (a follower's own state, each neighbour's state and
leader-velocity estimate, the leader's state, each command) is one impaired
:class:`transport.impairment.Channel`, the object the zenoh delay line of ``smdob run``
uses too.  Message semantics, the same in both paths:

- a message arriving at time a is usable from the first tick at or after a; a receiver
  uses the newest sequence number it has (older ones arriving late are dropped, as the
  inbox drops them).  States are sent at their tick; a leader-velocity estimate sent
  by a step at tick k is usable from tick k + 1 (the first one, sent when the follower
  starts, within its tick); a command sent at tick k may still act over [t_k, t_k+1);
- a follower starts when it has heard every key of its graph row, and then steps every
  tick on the newest samples it holds, with the stale policy of
  :meth:`smdob.follower.Follower.step` (``controller.stale_timeout_s`` and
  ``controller.stale_policy``); while its own measurement is older than the timeout it
  holds (:meth:`smdob.follower.Follower.idle_now`: no step, no command);
- the plant applies the newest command of each follower with zero-order hold, and the
  safe command (counted) before the first one and when no new command has arrived for
  ``plant.command_timeout_s``, as the plant process's watchdog does.

Two implementations of these semantics, held equal bit for bit by a test:

- :func:`simulate_network_reference` (:mod:`.reference`) runs the networked controllers'
  own code (:class:`smdob.follower.Follower`) over a :class:`transport.virtual.VirtualNetwork`
  that stands in for zenoh, message by message: slow (about 5 s per 30 s run) and plain;
  it is also what ``smdob sim`` runs for ``[clocks]``, each controller at its own instants;
- :func:`simulate_network` (:mod:`.fast`) is what ``smdob sim`` and ``smdob sweep`` use:
  a scheduling stage (:mod:`.schedule`) and a loop stage.

:mod:`.record` turns a run's network record into ``summary.json``'s and ``network.npz``'s.
"""

from .fast import simulate_network
from .record import describe, event_table, report
from .reference import simulate_network_reference

__all__ = ["describe", "event_table", "report", "simulate_network", "simulate_network_reference"]
