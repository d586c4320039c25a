"""Monte Carlo campaigns: many seeded lockstep SITL flights of the unmodified stack over swept parameters, on
this machine or a Dask cluster (`flightstack campaign FILE.yaml`; the README's "Campaigns").

The package, in the order of a campaign:

- `spec`: the campaign file, its validation (every problem: file, key, expected, found) and how a parameter is
  applied to the configuration document (any configuration key, or a fault's time, duration or strength);
- `sweep`: the expansion into runs (grid x list x seeded random sample, times the seeds), each keyed by its
  parameters and seed;
- `flight`: one run = one `sim.sitl.Sitl` lockstep flight -> a flat record of metrics;
- `executors`: the local process pool (default, embedded) and Dask distributed (the optional cluster extra); the
  engine of each does the scheduling, nothing here queues or talks to workers;
- `store`: one JSON Lines record per run, on disk as it ends (resume skips what is held; Parquet export);
- `engine`: the runs not held, through an executor, into the store, with progress on stderr;
- `aggregate`: per cell mean and 95 % interval of each metric, failure rates, worst seeds with the command that
  reproduces each; `plots`: a plot per swept axis; `bench`: `flightstack bench campaign`.

A run is deterministic for its seed, so the records (less their wall-clock ``timing``) are the same on any
executor and any number of workers.
"""
