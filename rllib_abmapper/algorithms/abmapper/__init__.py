"""AB-Mapper as an RLlib algorithm."""

from rllib_abmapper.algorithms.abmapper.abmapper import ABMapper, ABMapperConfig

__all__ = ["ABMapper", "ABMapperConfig"]
