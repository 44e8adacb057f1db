"""Moved to `algorithms.team.per_agent_targets`; this path stays for code and pickles naming it."""

from rllib_abmapper.algorithms.team.per_agent_targets import *
