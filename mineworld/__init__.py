"""mineworld: a fast numpy Minecraft-like world with MineRL's interface, playing the role of the
``minerl`` package.

``import mineworld`` registers the gymnasium ids
``mineworld/{Treechop,ObtainDiamond,ObtainDiamondDense,
ObtainIronPickaxe,ObtainIronPickaxeDense}-v0`` (raw MineRL dicts) and
``mineworld/{...}VectorObf-v0`` (MineRL 2020's obfuscated vectors), each with a native batched
``vector_entry_point``. ``make_env`` / ``make_vec_env`` take those ids or real ``MineRL*-v0`` ids
(the latter need ``minerl`` installed) and ``make_data_vec_env`` builds either to match a dataset;
``mineworld.data`` reads demonstrations like ``minerl.data`` (so ``import mineworld as minerl``
gives ``minerl.data.make``).
"""

from mineworld.registration import ENV_IDS, register_envs

register_envs()

from mineworld import data  # noqa: E402 - needs the ids
from mineworld.minerl_compat import make_data_vec_env, make_env, make_vec_env  # noqa: E402

__all__ = ["ENV_IDS", "data", "make_data_vec_env", "make_env", "make_vec_env", "register_envs"]
