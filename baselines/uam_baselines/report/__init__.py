"""Reports: ``uam-compare`` (:mod:`~uam_baselines.report.compare`), ``uam-experiments``
(:mod:`~uam_baselines.report.experiments`), ``uam-capacity`` (:mod:`~uam_baselines.report.capacity`),
the targets of a shipped policy (:mod:`~uam_baselines.report.targets`), plots and ``uam-bench``."""
