"""Kept for scripts written against older npss versions: the module moved to
:mod:`npss.experiment.config`, which this re-exports."""

from npss.experiment.config import *  # noqa: F403
from npss.experiment.config import __all__  # noqa: F401
