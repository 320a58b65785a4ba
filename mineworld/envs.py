"""gymnasium environments over ``rules.WorldBatch``: one batched implementation, served two ways.

``MineVectorEnv`` is the native vector env (``gymnasium.make_vec``): B worlds stepped by array ops,
with gymnasium's three autoreset modes (next-step by default, as gymnasium's own vector envs).
``MineEnv`` is the single env (``gymnasium.make``): the batch of one, not
a copy. Observations are MineRL's raw dicts or, with ``obfuscated=True``, VectorObf's
``{"pov", "vector"}``.

Actions are checked at the top of ``step`` (``check_action``) and a malformed one is refused with a
ValueError naming the key, shape, dtype or value: exactly the space's keys, the single env's shapes
((64,), scalars, (2,)) or the vector env's with one leading row per env (never reshaped), real
numbers (integers, float32, float64; not bool, complex or float16) with no NaN or infinity, binary
keys 0 or 1, enums whole numbers in range or MineRL's item names. Finite values outside a Box are
clipped, as MineRL takes them: its VectorObf decoder accepts any vector and clips what it decodes,
and its camera takes any angle (here |yaw| >= 15 turns 90 degrees either way).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from mineworld import items as T
from mineworld.obfuscation import ACTION_HIGH, ACTION_LOW, OBS_HIGH, OBS_LOW, Obfuscator
from mineworld.render import POV, make_atlas, render
from mineworld.rules import TASKS, RawActions, WorldBatch

POV_SPACE = spaces.Box(0, 255, (POV, POV, 3), np.uint8)
_OBF_KEYS, _RAW_KEYS = frozenset({"vector"}), frozenset({*T.KEYS, "camera", *T.ENUMS})


class MineRLDict(spaces.Dict):
    """gymnasium's Dict with minerl's ``noop()`` (alias ``no_op()``): every key at rest, as minerl's
    spaces give it: 0 for each Discrete (``"none"`` for the enums), zeros for each Box (in VectorObf
    envs the zero vector, as in MineRL, which is not the encoding of the raw no-op). ``batch_shape``
    prefixes every leaf's shape."""

    def noop(self, batch_shape: tuple[int, ...] = ()) -> dict[str, Any]:
        return {k: _noop(space, tuple(batch_shape)) for k, space in self.spaces.items()}

    no_op = noop


def _noop(space: spaces.Space, batch_shape: tuple[int, ...]) -> Any:
    if isinstance(space, MineRLDict):
        return space.noop(batch_shape)
    if isinstance(space, spaces.Discrete):
        return np.zeros(batch_shape, dtype=np.int64) if batch_shape else 0
    return np.zeros(batch_shape + space.shape, dtype=space.dtype)


def raw_action_space() -> MineRLDict:
    keys = {k: spaces.Discrete(2) for k in T.KEYS}
    camera = {"camera": spaces.Box(-180.0, 180.0, (2,), np.float32)}
    return MineRLDict(
        {**keys, **camera, **{k: spaces.Discrete(len(v)) for k, v in T.ENUMS.items()}}
    )


def raw_observation_space() -> MineRLDict:
    count = spaces.Box(0, T.MAX_COUNT, (), np.int64)
    mainhand = MineRLDict(
        {
            "type": spaces.Discrete(len(T.MAINHAND)),
            "damage": spaces.Box(0, 250, (), np.int64),
            "maxDamage": spaces.Box(0, 250, (), np.int64),
        }
    )
    return MineRLDict(
        {
            "pov": POV_SPACE,
            "inventory": MineRLDict({k: count for k in T.INVENTORY_ITEMS}),
            "equipped_items": MineRLDict({"mainhand": mainhand}),
        }
    )


def obf_action_space() -> MineRLDict:
    return MineRLDict({"vector": spaces.Box(ACTION_LOW, ACTION_HIGH, (64,), np.float32)})


def obf_observation_space() -> MineRLDict:
    return MineRLDict(
        {"pov": POV_SPACE, "vector": spaces.Box(OBS_LOW, OBS_HIGH, (64,), np.float32)}
    )


class MineBatch:
    """B worlds with MineRL's observation and action formats; no autoreset (the env classes decide
    that)."""

    def __init__(
        self,
        num_envs: int,
        task: str,
        obfuscated: bool,
        obf_key: int,
        texture_key: int,
        max_episode_steps: int | None,
        start_inventory: dict[str, int] | None,
        start_equipped: str | None,
    ):
        if task not in TASKS:
            raise ValueError(f"task={task!r} is not one of {sorted(TASKS)}")
        spec = TASKS[task]
        if not _is_count(num_envs):
            raise ValueError(
                f"num_envs={num_envs!r}: an env batch needs a whole number of envs >= 1"
            )
        if max_episode_steps is not None and not _is_count(max_episode_steps):
            raise ValueError(
                f"max_episode_steps={max_episode_steps!r}: must be a whole number >= 1, or None "
                f"for the task's own {spec.max_episode_steps}"
            )
        if max_episode_steps is not None:
            spec = type(spec)(**{**spec.__dict__, "max_episode_steps": int(max_episode_steps)})
        self.world = WorldBatch(num_envs, spec)
        self.obfuscated = obfuscated
        self.obfuscator = Obfuscator(obf_key)
        self.atlas = make_atlas(texture_key)
        self.start_inventory, self.start_equipped = start_inventory, start_equipped
        self.seed_rngs = [np.random.default_rng() for _ in range(num_envs)]

    def reseed(
        self, seed: int | Sequence[int | None] | None, index: np.ndarray | None = None
    ) -> None:
        """Env i's episodes draw their world seeds from a generator seeded with ``seed + i``, or
        with ``seed[i]`` for a list (``SyncVectorEnv``'s convention: ``[s, s + 1, ...]`` is the same
        as ``s``; None is random); only the envs ``index`` when given."""
        n = self.world.num_worlds
        if seed is None or isinstance(seed, (int, np.integer)):
            seed = [None if seed is None else int(seed) + i for i in range(n)]
        if isinstance(seed, (str, bytes)) or not isinstance(seed, (Sequence, np.ndarray)):
            raise TypeError(
                f"reset(seed={seed!r}): a seed is an int, None or a list of one per env, not a "
                f"{type(seed).__name__}"
            )
        for s in seed:
            if s is not None and not isinstance(s, (int, np.integer)):
                raise TypeError(
                    f"reset(seed=[..., {s!r}, ...]): each env's seed is an int or None, not a "
                    f"{type(s).__name__}"
                )
        if len(seed) != n:
            raise ValueError(
                f"reset(seed=[...]) needs one seed per env: {len(seed)} seeds for num_envs={n}"
            )
        for i in range(n) if index is None else index:
            self.seed_rngs[i] = np.random.default_rng(seed[i])

    def reset(self, index: np.ndarray, options: dict[str, Any] | None = None) -> None:
        options = options or {}
        unknown = set(options) - {"inventory", "equipped"}
        if unknown:
            raise ValueError(
                f"reset options {sorted(unknown)} are not supported; use 'inventory' and 'equipped'"
            )
        seeds = np.array([self.seed_rngs[i].integers(2**31) for i in index], dtype=np.int64)
        self.world.reset_worlds(
            index,
            seeds,
            options.get("inventory", self.start_inventory),
            options.get("equipped", self.start_equipped),
        )

    def observe(self, index: np.ndarray | slice = slice(None)) -> dict[str, Any]:
        w = self.world
        pov = render(w.tiles[index], w.pos[index], w.facing[index], self.atlas)
        # Copies, not views: the world updates its arrays in place (recipes, resets), and an
        # observation already handed out (or kept as info["final_obs"]) must not change with it.
        mainhand = w.mainhand[index].copy()
        damage = w.tool_damage[index][np.arange(len(mainhand)), mainhand]
        if self.obfuscated:
            return {
                "pov": pov,
                "vector": self.obfuscator.encode_state(w.inventory[index], mainhand, damage),
            }
        inventory = w.inventory[index].copy()
        return {
            "pov": pov,
            "inventory": {k: inventory[:, i] for i, k in enumerate(T.INVENTORY_ITEMS)},
            "equipped_items": {
                "mainhand": {
                    "type": mainhand,
                    "damage": damage,
                    "maxDamage": T.MAX_DAMAGE[mainhand],
                }
            },
        }

    def raw_actions(self, action: dict[str, Any]) -> RawActions:
        if self.obfuscated:
            vector = np.asarray(action["vector"], dtype=np.float32).reshape(
                self.world.num_worlds, 64
            )
            return self.obfuscator.decode_action(vector)
        b = self.world.num_worlds
        keys = np.stack([np.asarray(action[k]).reshape(b) for k in T.KEYS], axis=1).astype(bool)
        camera = (
            np.clip(np.asarray(action["camera"], dtype=np.float64), -180, 180)
            .astype(np.float32)
            .reshape(b, 2)
        )
        # names and ranges: check_action
        enums = {k: _enum_values(k, action[k], b) for k in T.ENUMS}
        return RawActions(keys=keys, camera=camera, **enums)

    def state_info(self) -> dict[str, np.ndarray]:
        """The raw state for logging (never for agents)."""
        w = self.world
        return {
            "inventory": w.inventory[:, : T.N_INVENTORY].copy(),
            "mainhand": w.mainhand.copy(),
            "diamond": w.inventory[:, T.ITEM["diamond"]].copy(),
            "dead": w.dead.copy(),
        }


def _enum_values(key: str, value: Any, batch: int) -> np.ndarray:
    """An enum action as (batch,) indices: ints, or MineRL's item names (``craft="planks"``) as its
    Enum takes."""
    array = np.asarray(value)
    if array.dtype.kind not in "USO":
        return array.astype(np.int64).reshape(batch)
    index = {name: i for i, name in enumerate(T.ENUMS[key])}
    return np.array([index[str(v)] for v in array.reshape(-1)], dtype=np.int64).reshape(batch)


class MineVectorEnv(VectorEnv):
    """Native vector env, with gymnasium's autoreset modes (``autoreset_mode``, declared in
    ``metadata``, as ``SyncVectorEnv`` has them):

    - ``NextStep`` (the default, gymnasium's): the step after an episode ends resets that env,
      ignoring its action, and returns the new episode's first observation with reward 0.
    - ``SameStep``: when an episode ends, the returned observation is already the next episode's
      first; ``info["final_obs"]`` is an object array holding each finished episode's last
      observation (None elsewhere; ``info["_final_obs"]`` marks the finished ones). The project's
      own rollouts use this mode (mineworld.make_vec_env).
    - ``Disabled``: nothing resets by itself; ``reset(options={"reset_mask": mask})`` resets the
      envs of a (num_envs,) bool mask, and stepping an ended env before that is refused.

    ``reset`` takes an int seed (env i gets ``seed + i``) or a list of one seed per env.
    ``info_state=True`` adds the raw state to info, for logging only; in same-step mode
    ``info["final_info"]`` then holds the ended episodes' last state, batched."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"]}

    def __init__(
        self,
        num_envs: int = 1,
        task: str = "ObtainDiamond",
        obfuscated: bool = True,
        obf_key: int = 0,
        texture_key: int = 0,
        max_episode_steps: int | None = None,
        start_inventory: dict[str, int] | None = None,
        start_equipped: str | None = None,
        info_state: bool = False,
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    ):
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"autoreset_mode={autoreset_mode!r}: one of "
                f"{[mode.value for mode in AutoresetMode]} (gymnasium.vector.AutoresetMode)"
            ) from None
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.core = MineBatch(
            num_envs,
            task,
            obfuscated,
            obf_key,
            texture_key,
            max_episode_steps,
            start_inventory,
            start_equipped,
        )
        self.num_envs = num_envs
        self.info_state = info_state
        self.render_mode = render_mode
        self.single_observation_space = (
            obf_observation_space() if obfuscated else raw_observation_space()
        )
        self.single_action_space = obf_action_space() if obfuscated else raw_action_space()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._all = np.arange(num_envs)
        self._obs: dict[str, Any] | None = None
        # the envs whose episode ended at the last step (next-step and disabled modes)
        self._ended = np.zeros(num_envs, dtype=bool)

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ):
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is not None:
            return self._reset_rows(self._reset_rows_of(mask), seed, options)
        if seed is not None:
            self.core.reseed(seed)
        first = seed[0] if isinstance(seed, Sequence) else seed  # [s, s + 1, ...] is the same as s
        first = None if first is None else int(first)
        super().reset(seed=first)
        if first is not None:
            self.single_action_space.seed(first)
            self.action_space.seed(first)
        self.core.reset(self._all, options)
        self._obs = self.core.observe()
        self._ended[:] = False
        return self._obs, self._info()

    def _reset_rows_of(self, mask: Any) -> np.ndarray:
        """The env indices of ``options["reset_mask"]``, checked as ``SyncVectorEnv`` checks it."""
        if not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_):
            raise TypeError(
                f"options['reset_mask'] must be a numpy bool array, got {type(mask).__name__}"
                + (f" of {mask.dtype}" if isinstance(mask, np.ndarray) else "")
            )
        if mask.shape != (self.num_envs,) or not mask.any():
            raise ValueError(
                f"options['reset_mask'] must be ({self.num_envs},) with at least one True, got "
                f"{mask.tolist()}"
            )
        return np.flatnonzero(mask)

    def _reset_rows(self, rows: np.ndarray, seed: Any, options: dict[str, Any]):
        """Reset the envs ``rows`` only (their seeds from ``seed`` as a full reset reads it)."""
        if self._obs is None:
            raise gymnasium.error.ResetNeeded(
                "reset(options={'reset_mask': ...}) before the first reset(): reset every env first"
            )
        if seed is not None:
            self.core.reseed(seed, rows)
        self._obs, self._ended[rows] = self._restarted(self._obs, rows, options), False
        return self._obs, self._info()

    def _restarted(
        self, obs: dict[str, Any], rows: np.ndarray, options: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        """A copy of ``obs`` whose rows ``rows`` are those envs' first observations after a reset
        (a copy: an observation already handed out must not change)."""
        restarted = _copy_tree(obs)
        self.core.reset(rows, options)
        _assign_rows(restarted, rows, self.core.observe(rows))
        return restarted

    def step(self, actions: dict[str, Any]):
        if self._obs is None:  # as the single env's OrderEnforcing does
            raise gymnasium.error.ResetNeeded("step() before reset(): call reset(seed=...) first")
        mode = self.autoreset_mode
        if mode == AutoresetMode.DISABLED and self._ended.any():
            raise gymnasium.error.ResetNeeded(
                f"envs {np.flatnonzero(self._ended).tolist()} ended and autoreset_mode is "
                "Disabled: reset them first with reset(options={'reset_mask': mask})"
            )
        check_action(actions, self.core.obfuscated, (self.num_envs,))
        core = self.core
        reward, terminated, truncated = core.world.step(core.raw_actions(actions))
        if mode == AutoresetMode.NEXT_STEP and self._ended.any():
            # the envs that ended at the last step start their next episode instead (their
            # worlds' step is discarded: the world seeds come from the env's own generator)
            starting = np.flatnonzero(self._ended)
            core.reset(starting)
            reward[starting], terminated[starting], truncated[starting] = 0, False, False
        obs = core.observe()
        info = self._info()
        ended = terminated | truncated
        done = np.flatnonzero(ended)
        if mode == AutoresetMode.SAME_STEP and done.size:
            # gymnasium's same-step convention: obs and info describe the new episodes' starts (as
            # reset() would) and final_obs / final_info the ended episodes' last step.
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in done:
                final_obs[i] = _unbatch(obs, self.single_observation_space, i)
            final = {
                "final_obs": final_obs,
                "_final_obs": ended,
                "final_info": info,
                "_final_info": ended,
            }
            obs = self._restarted(obs, done)
            info = {**self._info(), **final}
        elif mode != AutoresetMode.SAME_STEP:
            self._ended = ended
        self._obs = obs
        return obs, reward, terminated, truncated, info

    def _info(self) -> dict[str, Any]:
        return self.core.state_info() if self.info_state else {}

    def render(self):
        return None if self._obs is None else tuple(self._obs["pov"])


class MineEnv(gymnasium.Env):
    """Single env: the batch of one. ``reset(options={"inventory": {...}, "equipped": ...})`` sets
    the start, for evaluating one sub-task at a time; ``info`` is empty unless ``info_state=True``
    (logging only)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str = "ObtainDiamond",
        obfuscated: bool = True,
        obf_key: int = 0,
        texture_key: int = 0,
        max_episode_steps: int | None = None,
        start_inventory: dict[str, int] | None = None,
        start_equipped: str | None = None,
        info_state: bool = False,
        render_mode: str | None = None,
    ):
        self.core = MineBatch(
            1,
            task,
            obfuscated,
            obf_key,
            texture_key,
            max_episode_steps,
            start_inventory,
            start_equipped,
        )
        self.info_state = info_state
        self.render_mode = render_mode
        self.observation_space = obf_observation_space() if obfuscated else raw_observation_space()
        self.action_space = obf_action_space() if obfuscated else raw_action_space()
        self._obs: dict[str, Any] | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.core.reseed(seed)
            self.action_space.seed(seed)
        self.core.reset(np.zeros(1, dtype=np.int64), options)
        self._obs = _unbatch(self.core.observe(), self.observation_space)
        return self._obs, self._info()

    def step(self, action: dict[str, Any]):
        check_action(action, self.core.obfuscated, ())
        reward, terminated, truncated = self.core.world.step(self.core.raw_actions(action))
        self._obs = _unbatch(self.core.observe(), self.observation_space)
        return self._obs, float(reward[0]), bool(terminated[0]), bool(truncated[0]), self._info()

    def _info(self) -> dict[str, Any]:
        return _unbatch(self.core.state_info()) if self.info_state else {}

    def render(self):
        return None if self._obs is None else self._obs["pov"]


def check_action(action: Any, obfuscated: bool, batch_shape: tuple[int, ...]) -> None:
    """Refuse, with a ValueError naming what is wrong, an action that does not fit the action space:
    the single env's (``batch_shape`` ()) or a vector env's (``(num_envs,)``), VectorObf or raw (see
    the module docstring). Cheap enough for every step: a few array checks on the (B, 64) batch."""
    expected = _OBF_KEYS if obfuscated else _RAW_KEYS
    if not isinstance(action, Mapping):
        raise ValueError(
            f"an action is a dict with the keys {sorted(expected)}, got a {type(action).__name__}"
        )
    if action.keys() != expected:
        missing, unknown = (
            sorted(expected - action.keys()),
            sorted(map(str, action.keys() - expected)),
        )
        wrong = ", ".join(
            f"{what} {keys}" for what, keys in (("missing", missing), ("unknown", unknown)) if keys
        )
        raise ValueError(f"action keys: {wrong}; the space's keys are {sorted(expected)}")
    if obfuscated:
        _real(action["vector"], "vector", (*batch_shape, 64))
        return
    _real(action["camera"], "camera", (*batch_shape, 2))
    for key, n in [(k, 2) for k in T.KEYS] + [(k, len(v)) for k, v in T.ENUMS.items()]:
        _choice(action[key], key, n, batch_shape)


def _real(value: Any, key: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as an array of ``shape`` with a real, non-half dtype and finite values, else a
    ValueError."""
    array = np.asarray(value)
    kind = array.dtype.kind
    if not (kind in "iu" or (kind == "f" and array.itemsize in (4, 8))):
        raise ValueError(
            f"action[{key!r}] has dtype {array.dtype}; use float32, float64 or integers"
        )
    if array.shape != shape:
        rows = " (one row per env; nothing is reshaped)" if len(shape) > 1 else ""
        raise ValueError(f"action[{key!r}] has shape {array.shape}, expected {shape}{rows}")
    # A finite sum means every value is finite (NaN and infinity propagate); only then is the cheap
    # test enough.
    if kind == "f" and not math.isfinite(array.sum()) and not np.isfinite(array).all():
        where = np.argwhere(~np.isfinite(array))[0].tolist()
        raise ValueError(
            f"action[{key!r}] holds NaN or infinity (first at index {where}: "
            f"{array[tuple(where)].item()})"
        )
    return array


def _choice(value: Any, key: str, n: int, shape: tuple[int, ...]) -> None:
    """A Discrete(n) entry of ``shape``: whole numbers in 0..n-1, bools for a binary key, MineRL's
    item names for an enum."""
    array = np.asarray(value)
    if key in T.ENUMS and array.dtype.kind in "USO":
        unknown = sorted({str(v) for v in array.reshape(-1)} - set(T.ENUMS[key]))
        if unknown:
            raise ValueError(f"action[{key!r}] = {unknown[0]!r} is not one of {T.ENUMS[key]}")
    elif not (n == 2 and array.dtype == bool):
        array = _real(array, key, shape)
        bad = (array < 0) | (array >= n) | (array != np.round(array))
        if bad.any():
            raise ValueError(
                f"action[{key!r}] = {array[bad].ravel()[0].item()!r} is not one of 0..{n - 1}"
                + (f" ({', '.join(T.ENUMS[key])})" if key in T.ENUMS else "")
            )
    if array.shape != shape:
        raise ValueError(f"action[{key!r}] has shape {array.shape}, expected {shape}")


def _is_count(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 1


def _unbatch(tree, space: spaces.Space | None = None, row: int = 0):
    """Row ``row`` of every leaf: an np.int64 where ``space`` is Discrete (the mainhand type), else
    an array, as gymnasium's checker expects of each space."""
    if isinstance(tree, dict):
        return {k: _unbatch(v, None if space is None else space[k], row) for k, v in tree.items()}
    return np.int64(tree[row]) if isinstance(space, spaces.Discrete) else np.asarray(tree[row])


def _copy_tree(tree):
    return {k: _copy_tree(v) for k, v in tree.items()} if isinstance(tree, dict) else tree.copy()


def _assign_rows(tree, rows: np.ndarray, values) -> None:
    for k, v in tree.items():
        if isinstance(v, dict):
            _assign_rows(v, rows, values[k])
        else:
            v[rows] = values[k]
