"""mineworld: a fast numpy Minecraft-like world with MineRL's interface, playing the role of the ``minerl`` package.

``import mineworld`` registers the gymnasium ids ``mineworld/{Treechop,ObtainDiamond,ObtainDiamondDense}-v0``
(raw MineRL dicts) and ``mineworld/{...}VectorObf-v0`` (MineRL 2020's obfuscated vectors), each with a native
batched ``vector_entry_point``.
"""
from mineworld.registration import ENV_IDS, register_envs

register_envs()

__all__ = ["ENV_IDS", "register_envs"]
