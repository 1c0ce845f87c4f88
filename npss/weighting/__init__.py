"""The weighting step shared by every learner: the REPS dual in its global form
(:mod:`~npss.weighting.dual`, :mod:`~npss.weighting.global_weighting`) and its local form with the
locality kernel (:mod:`~npss.weighting.locality`, :mod:`~npss.weighting.local_duals`).
docs/algorithms.md, sections 3-7."""
