"""What a process of ``smdob run`` starts before its imports: opening its zenoh session
(:func:`transport.session.open_early`).  zenoh opens it in its own threads while the
interpreter imports numpy and the rest of the node (about 0.18 s of a restarted
controller's start), so the session's phase of that start went from 22 ms to 5-6 ms
(median, ``smdob bench --restart``).  Only ``python -m smdob.cli`` (how the launcher starts
its processes) does this; a process started by the ``smdob`` script opens its session after
its imports, as before.

The process's arguments are read here only for the session's endpoints and configuration
file; the parser reads them again.  Should the two readings differ (an argument written
``--listen=ENDPOINT``, or abbreviated as argparse allows), :func:`transport.session.open_session`
closes the early session and opens the one asked for, as it did before.
"""

from __future__ import annotations

from .args import PROCESS_ROLES

SESSION_FLAGS = ("--listen", "--connect", "--zenoh-config")


def start_session(argv: list[str]) -> None:
    """For a process role (``plant``, ``controller``, ``recorder``): its logging, as
    :func:`.commands.run_process` sets it, and its session, opening.  Anything else imports
    nothing here (not even zenoh)."""
    if not argv or argv[0] not in PROCESS_ROLES:
        return
    import zenoh

    from transport.security import LOG_FILTER
    from transport.session import open_early

    found: dict[str, list[str]] = {flag: [] for flag in SESSION_FLAGS}
    for flag, value in zip(argv, argv[1:]):
        if flag in found:
            found[flag].append(value)
    # before the session, whose open may log (a refused peer); run_process's own call is then a
    # no-op for zenoh, and still needed where a standby runs the command line in process
    zenoh.init_log_from_env_or(LOG_FILTER)
    config = found["--zenoh-config"]
    open_early(found["--listen"], found["--connect"], config[-1] if config else None)
