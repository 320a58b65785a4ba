"""The hierarchy run_hierarchy.py composes from the component scripts, one job per module.

* ``milestones``: Table 3, read from an episode's sparse rewards;
* ``policy``: the Hierarchy (the scheduler picks each env's agent) and its hand-over rules;
* ``events``: which changes of the observation vector are an item's pickup, learned from the demos;
* ``play``: playing a policy on ObtainDiamond, and the rollouts a shield learns from;
* ``components``: each artifact as a component script's run, and every method of ``--methods``;
* ``pipeline``: making what is missing, and loading a method's artifacts into a policy;
* ``jobs``: one training seed's (seed, method) jobs, here, in worker processes or as Ray tasks;
* ``stats``: the score distribution over seeds with bootstrap intervals;
* ``robustness``: sweep_keys.py's table over many keys, each run paired with another method's.

Imports point down: the world (mineworld) and the shared helpers (seihai) below the component
scripts, the scripts below this package, and this package below run_hierarchy.py, sweep_keys.py
and bench.py.
"""
