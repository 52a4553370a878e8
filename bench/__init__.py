"""fleetsafe's benchmark harness: `python -m bench` (`make bench`).

One invocation measures, on the reference scenario (motorway-hazards: three-lane straight
motorway, 5 km, 5400 veh/h, 600 s at 0.1 s steps, hazard model on):

1. plain `sumo` on the same network, demand, step length and collision settings (the floor);
2. SUMO's SSM device (TTC, DRAC, PET) on every vehicle;
   and two bare libsumo clients on the same route file (`bench.client_floor`): the step alone,
   and the step with every vehicle's state read as fleetsafe reads it: what any in-process
   client pays before doing work of its own;
3. fleetsafe runs (variant ``guided``: the whole assist) at penetration 0, 0.1, 0.5 and 1 with
   telemetry off, on with the default publish policy, and on for every vehicle every step, one
   subscriber each time; and p=0 (telemetry off) and 0.1 (default) without the hazard model:
   the run before its first event;
4. a campaign of 8 runs with 1 and with 2 local workers (parallel efficiency);
5. `fleetsafe threat` rows per second on 10^6 rows;
6. the REST API under 20 concurrent clients submitting and polling (p50 / p99 latency).

Every figure is the median of ``--repeat`` repetitions; every fleetsafe time is also given as a
ratio to (1) of the same invocation: (1) is timed next to (2) for the SSM ratio, and again
right before every run of (3), each run's ratio taken against the floor before it
(``plain_sumo_paired_s``), since this machine's speed drifts within an invocation. Results go
to ``bench/results.json`` and a table.
Benchmarks are not tests: the suite only checks that ``--quick`` (a tiny scenario) runs.
"""
