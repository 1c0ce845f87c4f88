"""The learners; names and ``make_learner`` live in :mod:`npss.registry`.

| name   | paper        | weighting (where)            | policy fitting (where)           |
|--------|--------------|------------------------------|----------------------------------|
| eager  | Alg. 1       | global NP-REPS dual (tell)   | weighted GP (tell)               |
| memory | Alg. 2       | local dual per query (ask)   | local Gaussian regression, CECER (ask) |
| hybrid | Alg. 3       | global NP-REPS dual (tell)   | local Gaussian regression, CECER (ask) |
| creps  | related work | global C-REPS dual (tell)    | linear-Gaussian policy (tell)    |

Memory and hybrid share :class:`npss.learners.local.LocallyWeightedLearner` and differ only in
their fit weights, as in the paper (Alg. 2 vs Alg. 3).
"""

from npss.learners.base import Learner, Proposals
from npss.registry import LEARNERS, learner_class, make_learner

__all__ = ["LEARNERS", "Learner", "Proposals", "learner_class", "make_learner"]
