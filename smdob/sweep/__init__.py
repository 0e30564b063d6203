"""``smdob sweep``: the impairment grid (``grid``), its pool of runs (``pool``), the
thresholds by bisection (``thresholds``), what it writes (``report``), chosen points over
real processes (``zenoh``) and the whole command (``run``)."""
