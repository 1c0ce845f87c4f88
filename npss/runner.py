"""Kept for scripts written against older npss versions: the module moved to
:mod:`npss.experiment.runner`, which this re-exports."""

from npss.experiment.runner import *  # noqa: F403
from npss.experiment.runner import __all__  # noqa: F401
