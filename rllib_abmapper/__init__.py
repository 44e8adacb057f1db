"""rllib_abmapper: AB-Mapper and Mapper for Ray RLlib."""

__version__ = "0.1.0"
