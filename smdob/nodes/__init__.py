"""The real-time processes of ``smdob run``: the plant simulator, the follower controllers
and the recorder, each its own OS process over zenoh, and the launcher that starts,
watches, faults and stops them.  They import no simulator."""
