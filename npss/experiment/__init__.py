"""The experiment around the learners: the typed configuration (:mod:`~npss.experiment.config`),
one seeded trial (:mod:`~npss.experiment.trial`), the runner with resume
(:mod:`~npss.experiment.runner`), the logs (:mod:`~npss.experiment.runlog`) and the checkpoints
(:mod:`~npss.experiment.checkpoint`). The log schema is in docs/logs.md."""
