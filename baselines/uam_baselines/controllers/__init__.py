"""Controllers: the rules (:mod:`~uam_baselines.controllers.rules`), learned policies as
controllers (:mod:`~uam_baselines.controllers.learned`) and the one registry of both by name
(:mod:`~uam_baselines.controllers.registry`)."""
