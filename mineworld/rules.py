"""The game's rules, stepped for a batch of worlds at once with array operations.

``WorldBatch`` holds the true state of B independent worlds (tiles, agent, inventory, tools, mining
progress) and ``step`` applies one raw MineRL action per world: turn, move, equip, craft, smelt,
place, attack, in that order. No Python loop runs over worlds or tiles here; only ``reset_worlds``
loops, once per finished episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mineworld import items as T
from mineworld.worldgen import PAD, WorldParams, generate

# north, east, south, west (row, col)
FACING = np.array([[-1, 0], [0, 1], [1, 0], [0, -1]], dtype=np.int64)


@dataclass(frozen=True)
class Task:
    """What an episode is: its world, reward, start and end. One per registered env family."""

    name: str
    # "sparse" (first time per item), "dense" (value x every increase) or "logs" (+1 per log)
    reward: str
    max_episode_steps: int
    world: WorldParams = field(default_factory=WorldParams)
    start_equipped: str = "none"
    start_inventory: tuple[tuple[str, int], ...] = ()
    logs_to_finish: int = 0  # > 0 ends the episode when this many logs are held (Treechop)
    goal_item: str = "diamond"  # holding it ends the episode (a success)


TASKS = {
    "Treechop": Task(
        "Treechop",
        "logs",
        2000,
        WorldParams(
            forest_fraction=0.6, tree_density=0.35, mountain_fraction=0.15, lake_fraction=0.06
        ),
        start_equipped="iron_axe",
        start_inventory=(("iron_axe", 1),),
        logs_to_finish=64,
    ),
    "ObtainDiamond": Task("ObtainDiamond", "sparse", 6000),
    "ObtainDiamondDense": Task("ObtainDiamondDense", "dense", 6000),
    # MineRL's ObtainIronPickaxe: ObtainDiamond's world and rewards, over once an iron pickaxe is
    # made.
    "ObtainIronPickaxe": Task("ObtainIronPickaxe", "sparse", 6000, goal_item="iron_pickaxe"),
    "ObtainIronPickaxeDense": Task(
        "ObtainIronPickaxeDense", "dense", 6000, goal_item="iron_pickaxe"
    ),
}


@dataclass
class RawActions:
    """A batch of raw MineRL actions as arrays: ``keys`` (B, 8) bool in ``items.KEYS`` order,
    ``camera`` (B, 2) degrees (pitch, yaw), and one int array (B,) per enum in ``items.ENUMS``."""

    keys: np.ndarray
    camera: np.ndarray
    craft: np.ndarray
    equip: np.ndarray
    nearbyCraft: np.ndarray  # noqa: N815 - MineRL's name
    nearbySmelt: np.ndarray  # noqa: N815
    place: np.ndarray

    @classmethod
    def noop(cls, batch: int) -> RawActions:
        zeros = np.zeros(batch, dtype=np.int64)
        return cls(
            np.zeros((batch, len(T.KEYS)), dtype=bool),
            np.zeros((batch, 2), dtype=np.float32),
            zeros,
            zeros.copy(),
            zeros.copy(),
            zeros.copy(),
            zeros.copy(),
        )


def _offsets(radius: int) -> np.ndarray:
    r = np.arange(-radius, radius + 1)
    return np.stack(np.meshgrid(r, r, indexing="ij"), -1).reshape(-1, 2)


NEARBY = _offsets(T.NEARBY_RADIUS)


class WorldBatch:
    """The true state of ``num_worlds`` worlds of one task. Arrays are batch-first and public, for
    the env, the renderer, the demonstrator and tests; agents never see them."""

    def __init__(self, num_worlds: int, task: Task):
        self.task = task
        b, side = num_worlds, task.world.size + 2 * PAD
        self.num_worlds = b
        self.tiles = np.zeros((b, side, side), dtype=np.uint8)
        self.tree_logs = np.zeros((b, side, side), dtype=np.uint8)
        self.pos = np.zeros((b, 2), dtype=np.int64)
        self.facing = np.zeros(b, dtype=np.int64)
        self.inventory = np.zeros((b, T.N_ITEMS), dtype=np.int64)
        self.mainhand = np.zeros(b, dtype=np.int64)  # index into items.MAINHAND
        # damage of the top item of each tool
        self.tool_damage = np.zeros((b, len(T.MAINHAND)), dtype=np.int64)
        # consecutive attack steps on the current target
        self.progress = np.zeros(b, dtype=np.int64)
        # (row, col, block, mainhand) being mined; -1: none
        self.target = np.full((b, 4), -1, dtype=np.int64)
        self.obtained = np.zeros((b, T.N_ITEMS), dtype=bool)  # sparse reward already paid
        self.steps = np.zeros(b, dtype=np.int64)
        self.dead = np.zeros(b, dtype=bool)
        self._rows = np.arange(b)
        self._goal = T.ITEM[task.goal_item]

    # ------------------------------------------------------------------ reset
    def reset_worlds(
        self,
        index: np.ndarray,
        seeds: np.ndarray,
        inventory: dict[str, int] | None = None,
        equipped: str | None = None,
    ) -> None:
        """Generate fresh worlds for the worlds in ``index``; ``inventory``/``equipped`` override
        the task's start (for evaluating one sub-task at a time)."""
        start_inventory = dict(self.task.start_inventory) if inventory is None else dict(inventory)
        equipped = self.task.start_equipped if equipped is None else equipped
        if equipped not in T.MAINHAND:
            raise ValueError(f"equipped={equipped!r} is not one of {T.MAINHAND}")
        for name, count in start_inventory.items():
            if name not in T.INVENTORY_ITEMS or not 0 <= count <= T.MAX_COUNT:
                raise ValueError(
                    f"start inventory {name!r}: {count} is not an item of {T.INVENTORY_ITEMS} "
                    f"with a count in [0, {T.MAX_COUNT}]"
                )
        for i, seed in zip(index, seeds):
            self.tiles[i], self.tree_logs[i], self.pos[i] = generate(int(seed), self.task.world)
            self.facing[i] = int(seed) % 4
        self.inventory[index] = 0
        for name, count in start_inventory.items():
            self.inventory[index, T.ITEM[name]] = count
        hand = T.HAND[equipped]
        tool_item = T.MAINHAND_ITEM[hand]
        if tool_item >= 0:
            self.inventory[index, tool_item] = np.maximum(self.inventory[index, tool_item], 1)
        self.mainhand[index] = hand
        self.tool_damage[index] = 0
        self.progress[index] = 0
        self.target[index] = -1
        self.obtained[index] = self.inventory[index] > 0
        self.steps[index] = 0
        self.dead[index] = False

    # ------------------------------------------------------------------ helpers
    def faced(self) -> np.ndarray:
        """(B, 2) tile each agent faces."""
        return self.pos + FACING[self.facing]

    def _tile(self, where: np.ndarray) -> np.ndarray:
        return self.tiles[self._rows, where[:, 0], where[:, 1]]

    def near(self, block: int) -> np.ndarray:
        """(B,) whether ``block`` is within NEARBY_RADIUS of each agent."""
        cells = self.pos[:, None, :] + NEARBY[None]
        return (self.tiles[self._rows[:, None], cells[..., 0], cells[..., 1]] == block).any(axis=1)

    def _apply_recipes(self, table: np.ndarray, choice: np.ndarray, allowed: np.ndarray) -> None:
        """Apply the first affordable alternative of recipe ``table[choice]`` where ``allowed``."""
        todo = allowed & (choice > 0)
        for alt in range(table.shape[1]):  # at most two alternatives (fuel), not a loop over worlds
            cost, gain = table[choice, alt, 0], table[choice, alt, 1]
            ok = todo & (self.inventory >= cost).all(axis=1)
            self.inventory += ok[:, None] * (gain - cost)
            todo &= ~ok
        np.minimum(self.inventory, T.MAX_COUNT, out=self.inventory)

    # ------------------------------------------------------------------ step
    def step(self, act: RawActions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance every world one step. Returns (reward, terminated, truncated), each (B,)."""
        before = self.inventory.copy()
        rows = self._rows
        keys = act.keys.astype(bool)

        # Turn: a yaw at or beyond the threshold turns 90 degrees; pitch is accepted and has no
        # effect.
        yaw = act.camera[:, 1]
        self.facing = (
            self.facing + (yaw >= T.CAMERA_TURN_DEGREES) - (yaw <= -T.CAMERA_TURN_DEGREES)
        ) % 4

        # Move one tile, forward/back along the facing, else strafe; water moves only on even steps.
        along = keys[:, T.KEY["forward"]].astype(np.int64) - keys[:, T.KEY["back"]]
        side = keys[:, T.KEY["right"]].astype(np.int64) - keys[:, T.KEY["left"]]
        direction = np.where(
            along[:, None] != 0,
            FACING[self.facing] * along[:, None],
            FACING[(self.facing + 1) % 4] * side[:, None],
        )
        dest = self.pos + direction
        dest_tile = self._tile(dest)
        in_water = self._tile(self.pos) == T.BLOCK["water"]
        can_move = T.WALKABLE[dest_tile] & ~(in_water & (self.steps % 2 == 1))
        # sneaking stops at a lava edge
        can_move &= ~(keys[:, T.KEY["sneak"]] & (dest_tile == T.BLOCK["lava"]))
        self.pos = np.where(can_move[:, None], dest, self.pos)
        self.dead |= self._tile(self.pos) == T.BLOCK["lava"]

        # Equip: "air" empties the hand; a tool needs to be held in the inventory.
        equip = act.equip  # EQUIP[i] names the same hand as MAINHAND[i] for i >= 1
        tool_item = T.MAINHAND_ITEM[equip]
        has = (tool_item < 0) | (self.inventory[rows, np.maximum(tool_item, 0)] > 0)
        self.mainhand = np.where((equip > 0) & has, equip, self.mainhand)

        # Craft anywhere; nearbyCraft needs a table, nearbySmelt a furnace within reach.
        self._apply_recipes(T.CRAFT_RECIPES, act.craft, np.ones_like(has))
        self._apply_recipes(
            T.NEARBY_CRAFT_RECIPES, act.nearbyCraft, self.near(T.BLOCK["crafting_table"])
        )
        self._apply_recipes(T.NEARBY_SMELT_RECIPES, act.nearbySmelt, self.near(T.BLOCK["furnace"]))

        # Place on the faced tile, else the first open neighbour (front, left, right, back).
        place_item = T.PLACE_ITEM[act.place]
        placing = (act.place > 0) & (self.inventory[rows, np.maximum(place_item, 0)] > 0)
        spot = np.full((self.num_worlds, 2), -1, dtype=np.int64)
        for turn in (0, 3, 1, 2):  # four candidate tiles, not a loop over worlds
            cand = self.pos + FACING[(self.facing + turn) % 4]
            free = T.PLACEABLE_ON[self._tile(cand)] & (spot[:, 0] < 0)
            spot = np.where(free[:, None], cand, spot)
        placing &= spot[:, 0] >= 0
        w = np.flatnonzero(placing)
        self.tiles[w, spot[w, 0], spot[w, 1]] = T.PLACE_BLOCK[act.place[w]]
        self.inventory[w, place_item[w]] -= 1

        # Attack: hold it for BREAK_HITS[block, mainhand] consecutive steps on the same faced tile,
        # block and tool. Any change restarts the count, so hits made bare-handed (or on open
        # ground, before placing a block there) never count towards a block that needs a tool.
        faced = self.faced()
        block = self._tile(faced)
        target = np.concatenate([faced, block[:, None], self.mainhand[:, None]], axis=1)
        attacking = keys[:, T.KEY["attack"]]
        same = (target == self.target).all(axis=1)
        self.progress = np.where(attacking, np.where(same, self.progress + 1, 1), 0)
        self.target = np.where(attacking[:, None], target, -1)
        hits = T.BREAK_HITS[block, self.mainhand]
        broken = attacking & (hits > 0) & (self.progress >= hits)
        w = np.flatnonzero(broken)
        ty, tx, blk = target[w, 0], target[w, 1], block[w]
        np.add.at(self.inventory, (w, T.DROP[blk]), 1)
        is_tree = blk == T.BLOCK["tree"]
        # Saturating: a tree tile written without a log count (a hand-edited scene) falls after one
        # log.
        logs_left = np.maximum(self.tree_logs[w, ty, tx].astype(np.int64) - is_tree, 0)
        self.tree_logs[w, ty, tx] = logs_left
        felled = ~is_tree | (logs_left == 0)
        self.tiles[w[felled], ty[felled], tx[felled]] = T.LEAVES[blk[felled]]
        self.progress[w] = 0
        # Tools wear by one per broken block; a worn-out tool is gone and the hand is empty.
        tool = T.MAINHAND_ITEM[self.mainhand] >= 0
        wear = broken & tool
        self.tool_damage[rows, self.mainhand] += wear
        worn = wear & (self.tool_damage[rows, self.mainhand] >= T.MAX_DAMAGE[self.mainhand])
        w = np.flatnonzero(worn)
        self.inventory[w, T.MAINHAND_ITEM[self.mainhand[w]]] -= 1
        self.tool_damage[w, self.mainhand[w]] = 0
        # A tool whose last copy is gone (worn out, or smelted away) leaves an empty hand.
        held = T.MAINHAND_ITEM[self.mainhand]
        gone = (held >= 0) & (self.inventory[rows, np.maximum(held, 0)] <= 0)
        self.mainhand = np.where(gone, T.HAND["air"], self.mainhand)
        np.minimum(self.inventory, T.MAX_COUNT, out=self.inventory)

        reward = self._reward(before)
        self.steps += 1
        terminated = self.dead | (self.inventory[:, self._goal] > 0)
        if self.task.logs_to_finish:
            terminated |= self.inventory[:, T.ITEM["log"]] >= self.task.logs_to_finish
        truncated = ~terminated & (self.steps >= self.task.max_episode_steps)
        return reward, terminated, truncated

    def _reward(self, before: np.ndarray) -> np.ndarray:
        gained = np.maximum(self.inventory - before, 0)
        if self.task.reward == "logs":
            return gained[:, T.ITEM["log"]].astype(np.float32)
        if self.task.reward == "dense":
            return (gained * T.REWARD).sum(axis=1).astype(np.float32)
        first = (gained > 0) & ~self.obtained
        self.obtained |= gained > 0
        return (first * T.REWARD).sum(axis=1).astype(np.float32)
