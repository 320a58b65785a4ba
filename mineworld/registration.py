"""gymnasium registration of the mineworld ids (one entry point and one vector entry point each)."""
from __future__ import annotations

import gymnasium

from mineworld.rules import TASKS

ENV_IDS = {f"mineworld/{task}{suffix}-v0": (task, suffix == "VectorObf")
           for task in TASKS for suffix in ("", "VectorObf")}


def register_envs() -> None:
    for env_id, (task, obfuscated) in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        kwargs = {"task": task, "obfuscated": obfuscated}
        gymnasium.register(env_id, entry_point="mineworld.envs:MineEnv",
                           vector_entry_point="mineworld.envs:MineVectorEnv", kwargs=kwargs)
