"""Old path of `rllib_abmapper.policies.lra_star`, kept for code and pickles that name it."""

from rllib_abmapper.policies.lra_star import LRAStarPolicy  # noqa: F401
