"""Mapper (independent per-agent A2C with evolution) and the two ablations of the paper."""

from rllib_abmapper.algorithms.mapper.mapper import (
    Mapper,
    MapperAttention,
    MapperAttentionConfig,
    MapperBicNet,
    MapperBicNetConfig,
    MapperConfig,
)

__all__ = [
    "Mapper",
    "MapperAttention",
    "MapperAttentionConfig",
    "MapperBicNet",
    "MapperBicNetConfig",
    "MapperConfig",
]
