"""Old path of `rllib_abmapper.policies.checkpoint`, kept for code and pickles that name it."""

from rllib_abmapper.policies.checkpoint import *
from rllib_abmapper.policies.checkpoint import DECISION_MARGIN, choose_actions  # noqa: F401
