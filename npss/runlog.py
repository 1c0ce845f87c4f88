"""Kept for scripts written against older npss versions: the module moved to
:mod:`npss.experiment.runlog`, which this re-exports."""

from npss.experiment.runlog import *  # noqa: F403
from npss.experiment.runlog import __all__  # noqa: F401
