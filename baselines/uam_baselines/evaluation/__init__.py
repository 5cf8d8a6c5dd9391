"""Flying controllers: paired episodes (:mod:`~uam_baselines.evaluation.evaluate`), many
controllers and conditions in parallel (:mod:`~uam_baselines.evaluation.runner`), streams
(:mod:`~uam_baselines.evaluation.stream_centralized`,
:mod:`~uam_baselines.evaluation.stream_decentralized`), and the paper's figures and
conditions (:mod:`~uam_baselines.evaluation.paper`)."""
