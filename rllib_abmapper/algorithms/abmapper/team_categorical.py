"""Moved to `algorithms.team.team_categorical`; this path stays for code and pickles naming it."""

from rllib_abmapper.algorithms.team.team_categorical import *
