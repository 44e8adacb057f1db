"""AB-Mapper as an RLlib algorithm.

Importing it registers `ABMapper` with Tune (`run: ABMapper`, `Tuner("ABMapper")`).
"""

from ray.tune.registry import register_trainable

from rllib_abmapper.algorithms.abmapper.abmapper import ABMapper, ABMapperConfig

__all__ = ["ABMapper", "ABMapperConfig"]

register_trainable(ABMapper.__name__, ABMapper)
