"""Policy files as data: cards (read, written, the ``"policy"`` entry), weights read without
unpickling, and the networks a card may name (:mod:`~uam_baselines.policies.extractors`,
:mod:`~uam_baselines.policies.slots`). Imports nothing else of :mod:`uam_baselines`."""
