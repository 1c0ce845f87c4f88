"""The policy-fitting step: the weighted GP of the eager learner (:mod:`~npss.fitting.gp`), and the
locally weighted linear Gaussian with controlled entropy reduction of the memory-based and hybrid
learners (:mod:`~npss.fitting.regression`, :mod:`~npss.fitting.cecer`,
:mod:`~npss.fitting.local_fit`). docs/algorithms.md, sections 5.6-5.8, 6 and 8."""
