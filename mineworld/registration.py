"""gymnasium registration of the mineworld ids (one entry point and one vector entry point each)."""

from __future__ import annotations

import gymnasium

from mineworld.rules import TASKS

ENV_IDS = {
    f"mineworld/{task}{suffix}-v0": (task, suffix == "VectorObf")
    for task in TASKS
    for suffix in ("", "VectorObf")
}


def register_envs() -> None:
    for env_id, (task, obfuscated) in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        kwargs = {"task": task, "obfuscated": obfuscated}
        # spec.max_episode_steps is the task's own limit (the world truncates there too), as
        # MineRL's specs say.
        gymnasium.register(
            env_id,
            entry_point="mineworld.envs:MineEnv",
            vector_entry_point="mineworld.envs:MineVectorEnv",
            kwargs=kwargs,
            max_episode_steps=TASKS[task].max_episode_steps,
        )
