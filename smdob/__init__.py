"""smdob: the scenarios, engines, processes, sweeps and command line above the three
lower packages (``controller``, ``plant_sim``, ``transport``).  See docs/architecture.md."""
