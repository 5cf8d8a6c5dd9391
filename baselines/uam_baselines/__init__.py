"""Controllers, learners, evaluation and reports over the ``uam`` environments.

The subpackages are layers; each imports only those below it (the table is
``tests/test_architecture.py``'s ``LAYERS``, the reasons are in ``docs/design.md``):

* :mod:`uam_baselines.policies`: policy files as data (cards, weights, networks);
* :mod:`uam_baselines.controllers`: the rules and the registry of every controller by name;
* :mod:`uam_baselines.evaluation`: flying controllers over scenarios and streams, the paper's conditions;
* :mod:`uam_baselines.learn`: the trainers (PPO centralized and decentralized, DAgger), seeds;
* :mod:`uam_baselines.report`: comparisons, experiments, capacity, plots, benchmarks;
* :mod:`uam_baselines.integrations`: adapters for other libraries (RLlib).

Leaf modules beside them: :mod:`uam_baselines.signals` (Ctrl-C / SIGTERM),
:mod:`uam_baselines.flags` (config fields that are flags, argument types),
:mod:`uam_baselines.progress` (progress bars); on top, :mod:`uam_baselines.cli`, what the
command-line tools (:mod:`uam_scripts`) share.
"""
