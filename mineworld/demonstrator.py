"""The scripted demonstrator: a human-like player that sees the true world state and plays the tech
tree.

``play_episode`` plays one episode of a task in a fresh world with a randomly drawn human-like
skill, acting only through raw MineRL actions (so every step is legal), and returns everything the
dataset writer needs.

How it plays: every step it picks the next subgoal from its inventory by walking the tech tree
backwards (diamond needs an iron pickaxe, which needs 3 ingots, a table and sticks, ...), so it
recovers by itself when a tool wears out or a craft was wasted. Subgoals are craft/equip/place/smelt
clicks, or "reach" goals: face one of a set of blocks (a tree, stone, an ore) or stand near a table
or furnace. A reach goal is served by a cost-to-go field (Dijkstra from the goal tiles, digging
through stone allowed at a cost, lava never entered), computed once per subgoal and followed
greedily, so slips and detours need no replanning; it is replanned only when the goal vanished or
the way got blocked. Human imperfection (slips, idling, detours, camera jitter, wasted crafts,
impatient mining, giving up) comes from a per-trajectory ``Skill`` drawn from ``skill_seed``.
"""

from __future__ import annotations

import argparse
import heapq
import random
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from mineworld import cli
from mineworld import items as T
from mineworld.envs import MineBatch
from mineworld.render import VIEW
from mineworld.rules import FACING, TASKS, RawActions, WorldBatch

REWARD_ITEMS = tuple(T.REWARD_VALUES)  # the 12 items the reward pays for, log .. diamond
_INF = float("inf")
_I = T.ITEM
_B = T.BLOCK
FORWARD, BACK, LEFT, RIGHT, JUMP, SNEAK, SPRINT, ATTACK = range(len(T.KEYS))
TURN = T.CAMERA_TURN_DEGREES
# Goal block sets of the "face" subgoals.
TREE = frozenset({_B["tree"]})
STONE = frozenset({_B["stone"]})
DIAMOND = frozenset({_B["diamond_ore"]})
IRON_OR_COAL = frozenset({_B["iron_ore"], _B["coal_ore"]})
IRON = frozenset({_B["iron_ore"]})
FUEL = frozenset({_B["coal_ore"], _B["tree"]})
# Table recipes the player makes: their material and how much of it.
_RECIPE = {
    "wooden_pickaxe": ("planks", 3),
    "stone_pickaxe": ("cobblestone", 3),
    "iron_pickaxe": ("iron_ingot", 3),
    "furnace": ("cobblestone", 8),
}


@dataclass
class Episode:
    """One demonstration. N steps: ``pov`` and ``obs_vector`` have N+1 rows (the last is the final
    observation), ``action_vector`` and the reward arrays N rows."""

    pov: np.ndarray  # (N+1, 64, 64, 3) uint8
    obs_vector: np.ndarray  # (N+1, 64) float32, VectorObf state under obf_key
    action_vector: np.ndarray  # (N, 64) float32, VectorObf encoding of the raw actions taken
    # env name -> (N,) float32: "Treechop", or "ObtainDiamond" and "ObtainDiamondDense"
    rewards: dict[str, np.ndarray]
    success: bool  # the task's goal reached (64 logs / a diamond)
    meta: dict = field(default_factory=dict)  # world_seed, skill parameters, items obtained, ...
    # the N raw actions taken (for the raw, non-VectorObf datasets)
    raw_actions: RawActions | None = None
    # N+1 rows: "inventory" (18 items), "mainhand", "damage"
    raw_state: dict[str, np.ndarray] | None = None


def _enter_costs() -> list[list[float]]:
    """Per mainhand type, per block: steps to get onto that tile from a neighbour. Walking costs 1,
    wading 2 (water moves every other step), digging through hits + 1, and lava, trees, tables,
    bedrock are walls."""
    cost = np.full((len(T.MAINHAND), T.N_BLOCKS), _INF)
    for name in ("grass", "sand", "path", "torch"):
        cost[:, _B[name]] = 1.0
    cost[:, _B["water"]] = 2.0
    for name in ("stone", "coal_ore", "iron_ore", "diamond_ore", "cobblestone", "dirt"):
        hits = T.BREAK_HITS[_B[name]]
        cost[:, _B[name]] = np.where(hits > 0, hits + 1.0, _INF)
    return cost.tolist()


ENTER_COST = _enter_costs()


@dataclass(frozen=True)
class Skill:
    """One player's habits, fixed for a trajectory."""

    quality: float  # latent skill in [0, 1): the other knobs are drawn around it
    slip: float  # per-step probability of a random action instead of the intended one
    idle: float  # per-step probability of pausing
    idle_len: int  # longest pause, steps
    reaction: int  # most idle steps before starting a new subgoal
    detour: float  # per-subgoal probability of wandering off a few steps first
    detour_len: int  # longest detour, steps
    distraction: float  # per-step probability of wandering off on a detour
    # per-step probability of letting go of attack while mining (progress restarts)
    impatience: float
    # per-craft probability of a wasted planks/sticks click before the intended one
    wasted_craft: float
    wrong_tool: float  # per-tool-craft probability of clicking the axe instead of the pickaxe
    strafe: float  # probability of strafing to a side tile rather than turning to face it
    turn_yaw: tuple[float, float]  # |yaw| range of a turn, degrees (>= 15 turns)
    yaw_jitter: float  # |yaw| bound while not turning, degrees (< 15)
    pitch_std: float  # pitch noise, degrees (pitch has no effect)
    sneak_near_lava: bool
    log_target: int  # logs chopped before the first crafts
    # cobblestone dug before the stone pickaxe (3 for it + 8 for the furnace + spare)
    cobble_target: int
    # walks back to a table/furnace this close (Manhattan) instead of making a new one
    walk_back: int
    gather_coal: bool  # mines coal for fuel on the way to iron (else burns planks)
    patience: int  # steps without a new item before giving up
    quit_step: int  # step at which the player stops regardless (-1: never)


def draw_skill(rng: random.Random, task: str) -> Skill:
    """A random human: one latent quality, the habits scattered around it."""
    q = rng.random()
    bad = 1.0 - q
    turn_low = rng.uniform(30.0, 60.0)
    # share of players who stop at a random time, bored
    quit_rate = 0.1 if task == "Treechop" else 0.4
    return Skill(
        quality=q,
        slip=0.01 + 0.12 * bad * rng.random(),
        idle=0.003 + 0.06 * bad * bad * rng.uniform(0.5, 1.0),
        idle_len=rng.randint(3, 10 + int(150 * bad)),
        reaction=rng.randint(0, 2 + int(12 * bad)),
        detour=0.05 + 0.8 * bad * rng.random(),
        detour_len=rng.randint(3, 6 + int(80 * bad)),
        distraction=0.002 + 0.04 * bad * bad * rng.uniform(0.5, 1.0),
        impatience=0.1 * bad * rng.random(),
        wasted_craft=0.15 * rng.random(),
        wrong_tool=0.4 * bad * rng.random(),
        strafe=0.5 * rng.random(),
        turn_yaw=(turn_low, rng.uniform(turn_low, 90.0)),
        yaw_jitter=rng.uniform(0.0, 12.0),
        pitch_std=rng.uniform(0.0, 10.0),
        sneak_near_lava=rng.random() < 0.7,
        log_target=rng.randint(5, 8),
        cobble_target=11 + rng.randint(0, 4),
        walk_back=rng.randint(6, 24),
        gather_coal=rng.random() < 0.85,
        patience=rng.randint(400, 900) + int((500 if task == "Treechop" else 2500) * q),
        quit_step=rng.randint(50, TASKS[task].max_episode_steps // 6)
        if rng.random() < quit_rate
        else -1,
    )


def distance_field(
    cost: list[float], sources: np.ndarray, start: int, side: int, slack: float = 8.0
) -> list[float]:
    """Cost-to-go from every tile to the nearest goal tile of ``sources`` (flat indices into the
    side x side grid), where ``cost[i]`` is the cost of stepping onto tile i (inf: a wall).

    Dijkstra from the goals, ordered A*-style by the Manhattan distance to the agent's tile
    ``start`` (every step costs >= 1, so the order is consistent) and stopped ``slack`` past the
    agent: it settles the tiles around the agent's best route, not the whole map; the other values
    stay upper bounds, which greedy following tolerates.
    """
    dist = [_INF] * len(cost)
    r0, c0 = divmod(start, side)
    rows, cols = np.divmod(sources, side)
    heuristic = np.abs(rows - r0) + np.abs(cols - c0)
    heap = list(zip(heuristic.tolist(), sources.tolist()))
    heapq.heapify(heap)
    for s in sources.tolist():
        dist[s] = 0.0
    limit = _INF
    offsets = (-side, 1, side, -1)
    while heap:
        f, u = heapq.heappop(heap)
        if f > limit:
            break
        d = dist[u]
        ru, cu = divmod(u, side)
        if f > d + abs(ru - r0) + abs(cu - c0):
            continue  # a stale entry: u was reached more cheaply since
        if u == start:
            limit = d + slack
        via = d + cost[u]
        for off in offsets:
            v = u + off
            if via < dist[v] and cost[v] < _INF:  # the bedrock border keeps v inside the map
                dist[v] = via
                rv, cv = divmod(v, side)
                heapq.heappush(heap, (via + abs(rv - r0) + abs(cv - c0), v))
    return dist


def _neighbours(mask: np.ndarray) -> np.ndarray:
    """Tiles with a 4-neighbour in ``mask`` (the map's bedrock border keeps the roll's wrap-around
    harmless)."""
    return np.roll(mask, 1, 0) | np.roll(mask, -1, 0) | np.roll(mask, 1, 1) | np.roll(mask, -1, 1)


class Player:
    """The scripted human. ``act()`` returns one raw action as
    (pressed key indices, pitch, yaw, enum name or None, enum value)."""

    def __init__(self, world: WorldBatch, task: str, skill: Skill, rng: random.Random):
        self.world, self.task, self.skill, self.rng = world, task, skill, rng
        self.side = world.tiles.shape[-1]
        self.tiles = world.tiles[0].reshape(-1)  # a view: the world edits tiles in place
        self.offsets = [int(r) * self.side + int(c) for r, c in FACING]
        self.wood_done = self.cobble_done = False
        self.intent: tuple | None = None
        self.field_key: tuple | None = None
        self.dist: list[float] = []
        self.exploring = False
        # the tiles ever on screen: its map memory
        self.seen = np.zeros((self.side, self.side), dtype=bool)
        self.idle_left = self.wander_left = 0

    # ------------------------------------------------------------------ reading the screen
    def _read(self) -> None:
        w = self.world
        self.inv = w.inventory[0].tolist()
        self.hand = int(w.mainhand[0])
        self.facing = int(w.facing[0])
        r, c = (int(v) for v in w.pos[0])
        self.row, self.col, self.here = r, c, r * self.side + c
        rad = VIEW // 2
        self.seen[r - rad : r + rad + 1, c - rad : c + rad + 1] = True

    def _near(self, block: int) -> bool:
        """The block within crafting reach (what nearbyCraft / nearbySmelt check)."""
        rad, grid = T.NEARBY_RADIUS, self.world.tiles[0]
        return bool(
            (
                grid[self.row - rad : self.row + rad + 1, self.col - rad : self.col + rad + 1]
                == block
            ).any()
        )

    def _closest(self, block: int) -> int:
        """Manhattan distance to the nearest such block (a large number when there is none)."""
        where = np.flatnonzero(self.tiles == block)
        if where.size == 0:
            return 10**9
        rows, cols = np.divmod(where, self.side)
        return int((np.abs(rows - self.row) + np.abs(cols - self.col)).min())

    # ------------------------------------------------------------------ the tech tree, backwards
    def _subgoal(self) -> tuple:
        """The next thing to do, from the inventory alone (plus two "done gathering" flags)."""
        inv = self.inv
        if self.task == "Treechop":
            return ("face", TREE)
        if inv[_I["iron_pickaxe"]]:
            return self._mine(DIAMOND)
        if inv[_I["iron_ingot"]] >= 3:
            return self._table_craft("iron_pickaxe")
        if inv[_I["stone_pickaxe"]]:
            return self._furnace() or self._ores() or self._smelt()
        if inv[_I["wooden_pickaxe"]]:
            self.cobble_done |= inv[_I["cobblestone"]] >= self.skill.cobble_target
            if not self.cobble_done:
                return self._mine(STONE)
            return self._furnace() or self._table_craft("stone_pickaxe")  # both while at the table
        self.wood_done |= inv[_I["log"]] >= self.skill.log_target
        if not self.wood_done:
            return ("face", TREE)
        return self._table_craft("wooden_pickaxe")

    def _equip(self, tool: str) -> tuple | None:
        return None if self.hand == T.HAND[tool] else ("equip", T.EQUIP.index(tool))

    def _mine(self, targets: frozenset) -> tuple:
        """Dig one of ``targets`` with the best pickaxe held (the callers hold one)."""
        tool = next(
            t for t in ("iron_pickaxe", "stone_pickaxe", "wooden_pickaxe") if self.inv[_I[t]]
        )
        return self._equip(tool) or ("face", targets)

    def _planks(self, n: int) -> tuple | None:
        if self.inv[_I["planks"]] >= n:
            return None
        return ("craft", T.CRAFT.index("planks")) if self.inv[_I["log"]] else ("face", TREE)

    def _sticks(self) -> tuple | None:
        if self.inv[_I["stick"]] >= 2:
            return None
        return self._planks(2) or ("craft", T.CRAFT.index("stick"))

    def _station(self, block: str, make: tuple | None) -> tuple | None:
        """Get within reach of a table/furnace: walk back to a close one, place one held, else make
        one (``make``: the subgoal towards making one, None when it can be made now)."""
        b = _B[block]
        if self._near(b):
            return None
        closest = self._closest(b)
        if closest <= self.skill.walk_back:
            return ("near", b)
        if self.inv[_I[block]]:
            return ("place", T.PLACE.index(block))
        if make is not None and closest < 10**9 and make[0] == "face":
            return ("near", b)  # nothing to make one from: go back to the old one
        return make

    def _table_craft(self, item: str) -> tuple | None:
        """Craft ``item`` at a table: gather its material and sticks, get to a table, click."""
        material, n = _RECIPE[item]
        if self.inv[_I[material]] < n:  # (iron ingots: the caller holds 3)
            return self._planks(n) if material == "planks" else self._mine(STONE)
        if item != "furnace" and self.inv[_I["stick"]] < 2:
            return self._sticks()
        table = self._planks(4) or ("craft", T.CRAFT.index("crafting_table"))
        return self._station("crafting_table", table) or ("nearbyCraft", T.NEARBY_CRAFT.index(item))

    def _furnace(self) -> tuple | None:
        """Make a furnace unless one is held or placed."""
        if self.inv[_I["furnace"]] or self._closest(_B["furnace"]) < 10**9:
            return None
        return self._table_craft("furnace")

    def _ores(self) -> tuple | None:
        """Mine iron ore up to 3 (counting ingots), and coal on the way for fuel."""
        inv = self.inv
        if inv[_I["iron_ingot"]] + inv[_I["iron_ore"]] >= 3:
            return None
        coal_short = inv[_I["iron_ingot"]] + inv[_I["coal"]] < 3
        return self._mine(IRON_OR_COAL if self.skill.gather_coal and coal_short else IRON)

    def _smelt(self) -> tuple:
        """Smelt the iron ore at a furnace, with coal or else planks for fuel."""
        inv = self.inv
        if inv[_I["coal"]] + inv[_I["planks"]] == 0:
            return ("craft", T.CRAFT.index("planks")) if inv[_I["log"]] else self._mine(FUEL)
        make = self._table_craft("furnace")
        return self._station("furnace", make) or ("nearbySmelt", T.NEARBY_SMELT.index("iron_ingot"))

    # ------------------------------------------------------------------ acting
    def act(self) -> tuple:
        self._read()
        rng, skill = self.rng, self.skill
        goal = self._subgoal()
        # a new subgoal: a human takes a moment, and sometimes wanders off first
        if goal != self.intent:
            self.intent = goal
            self.idle_left = max(self.idle_left, rng.randint(0, skill.reaction))
            if rng.random() < skill.detour:
                self.wander_left = rng.randint(1, skill.detour_len)
        if self.wander_left == 0 and rng.random() < skill.distraction:
            self.wander_left = rng.randint(1, skill.detour_len)
        if self.idle_left == 0 and rng.random() < skill.idle:
            self.idle_left = rng.randint(1, skill.idle_len)
        if self.idle_left:
            self.idle_left -= 1
            return self._finish((), self._yaw_jitter())
        if self.wander_left:
            self.wander_left -= 1
            return self._wander()
        if rng.random() < skill.slip:
            return self._slip()
        kind, arg = goal
        if kind == "face" or kind == "near":
            return self._reach(arg, kind == "face")
        if kind == "place" and not any(
            T.PLACEABLE_ON[self.tiles[self.here + o]] for o in self.offsets
        ):
            return self._make_room()
        if (
            kind == "nearbyCraft"
            and T.NEARBY_CRAFT[arg].endswith("pickaxe")
            and rng.random() < skill.wrong_tool
        ):
            # the axe of the same material sits next to the pickaxe, and takes the same materials
            arg -= 1
        # an extra click on the wrong recipe
        if kind == "craft" and rng.random() < skill.wasted_craft:
            arg = T.CRAFT.index(
                "stick"
                if arg == T.CRAFT.index("planks") and self.inv[_I["planks"]] >= 2
                else "planks"
            )
        return self._finish((), self._yaw_jitter(), kind, arg)

    def _reach(self, targets, face: bool) -> tuple:
        """One step towards facing a block of ``targets`` (face) or standing near block ``targets``;
        when no target block has been seen yet, one step of exploring."""
        tiles, here, cost = self.tiles, self.here, ENTER_COST[self.hand]
        ahead = here + self.offsets[self.facing]
        if face and tiles[ahead] in targets:
            return self._attack()
        key = (face, targets, self.hand)
        if self.exploring and (
            self.dist[here] == 0.0 or np.isin(self._window(), list(targets)).any()
        ):
            self.field_key = None  # reached the unknown, or spotted a target: look again
        for fresh in (False, True):
            if fresh or key != self.field_key or self.dist[here] == _INF:
                self._plan(key, targets, face, cost)
            best, best_d = _INF, -1
            for turn in (0, 1, 3, 2):  # prefer straight on, then the sides
                d = (self.facing + turn) % 4
                y = here + self.offsets[d]
                block = tiles[y]
                value = (
                    0.0
                    if face and not self.exploring and block in targets
                    else cost[block] + self.dist[y]
                )
                if value < best:
                    best, best_d = value, d
            if best <= self.dist[here]:  # the field still holds
                return self._step_towards(best_d)
            self.field_key = None  # stale: the goal vanished or the way got blocked
        self.wander_left = 20  # unreachable from here: wander, then look again
        return self._wander()

    def _window(self) -> np.ndarray:
        """The tiles on screen (the view is a VIEW x VIEW square around the agent, whatever the
        facing)."""
        rad = VIEW // 2
        return self.world.tiles[
            0, self.row - rad : self.row + rad + 1, self.col - rad : self.col + rad + 1
        ]

    def _plan(self, key: tuple, targets, face: bool, cost: list[float]) -> None:
        """A fresh cost-to-go field to the goal: the standable tiles next to a seen target block
        (face), or within crafting reach of block ``targets``; with no target seen, to the edge of
        the unexplored."""
        side, tiles = self.side, self.world.tiles[0]
        standable = np.asarray(cost)[tiles] < _INF
        if face:
            goal = np.isin(tiles, list(targets)) & self.seen
            goal_tiles = _neighbours(goal) & standable & ~goal
        else:
            rad, goal_tiles = T.NEARBY_RADIUS, np.zeros((side, side), dtype=bool)
            for r, c in np.argwhere(tiles == targets):
                goal_tiles[r - rad : r + rad + 1, c - rad : c + rad + 1] = True
            goal_tiles &= standable
        self.exploring = not goal_tiles.any()
        if self.exploring:  # go and look: the unseen tiles at the edge of the seen ones
            goal_tiles = _neighbours(self.seen) & ~self.seen & standable
            if face and not targets & TREE:  # minerals are in the mountains: look there first
                rocky = goal_tiles & ~T.WALKABLE[tiles]
                goal_tiles = rocky if rocky.any() else goal_tiles
        grid = np.asarray(cost)[self.tiles].tolist()
        self.dist = distance_field(grid, np.flatnonzero(goal_tiles), self.here, side)
        self.field_key = key

    def _step_towards(self, d: int) -> tuple:
        """Move onto (or dig into, or attack) the neighbour in world direction ``d``."""
        y = self.here + self.offsets[d]
        turn = (d - self.facing) % 4
        # a block: face it and hit it (a turn and a hit fit in one step)
        if not T.WALKABLE[self.tiles[y]]:
            return self._attack() if turn == 0 else self._finish((ATTACK,), self._turn_yaw(turn))
        if turn == 0:
            return self._finish((FORWARD,), self._yaw_jitter())
        rng = self.rng
        if turn == 2:
            return (
                self._finish((BACK,), self._yaw_jitter())
                if rng.random() < 0.5 * self.skill.strafe
                else self._finish((), self._turn_yaw(rng.choice((1, 3))))
            )
        if rng.random() < self.skill.strafe:
            return self._finish((RIGHT if turn == 1 else LEFT,), self._yaw_jitter())
        # turn, then walk the new way, in one step
        return self._finish((FORWARD,), self._turn_yaw(turn))

    def _attack(self) -> tuple:
        if self.rng.random() < self.skill.impatience:
            return self._finish((), self._yaw_jitter())
        return self._finish((ATTACK,), self._yaw_jitter())

    def _make_room(self) -> tuple:
        """Nowhere to place a block (in water, or walled in): dig out a neighbour, else step
        elsewhere."""
        cost = ENTER_COST[self.hand]
        for d in range(4):
            block = self.tiles[self.here + self.offsets[d]]
            if not T.WALKABLE[block] and cost[block] < _INF:
                return self._step_towards(d)
        return self._wander()

    def _wander(self) -> tuple:
        """A random walk step (never into lava: the key choice is sanitised in ``_finish``)."""
        rng = self.rng
        if rng.random() < 0.3:
            return self._finish((FORWARD,), self._turn_yaw(rng.choice((1, 3))))
        return self._finish((FORWARD,), self._yaw_jitter())

    def _slip(self) -> tuple:
        """A random action: keys pressed at random, maybe a turn."""
        rng = self.rng
        pressed = tuple(k for k in range(len(T.KEYS)) if rng.random() < 0.2)
        yaw = self._turn_yaw(rng.choice((1, 3))) if rng.random() < 0.3 else self._yaw_jitter()
        return self._finish(pressed, yaw)

    def _turn_yaw(self, turn: int) -> float:
        """A yaw that turns right (turn 1) or left (turn 3) by 90 degrees; a half turn takes two
        steps."""
        yaw = self.rng.uniform(*self.skill.turn_yaw)
        return -yaw if turn == 3 else yaw

    def _yaw_jitter(self) -> float:
        j = self.skill.yaw_jitter
        return self.rng.uniform(-j, j)

    def _finish(self, pressed: tuple, yaw: float, enum: str | None = None, value: int = 0) -> tuple:
        """Add pitch noise, and sneak where the move would step onto lava (or near it, if
        cautious)."""
        f = (self.facing + (yaw >= TURN) - (yaw <= -TURN)) % 4
        if FORWARD in pressed or BACK in pressed or LEFT in pressed or RIGHT in pressed:
            along = (FORWARD in pressed) - (BACK in pressed)
            side = (RIGHT in pressed) - (LEFT in pressed)
            d = (
                f
                if along > 0
                else (f + 2) % 4
                if along < 0
                else (f + 1) % 4
                if side > 0
                else (f + 3) % 4
            )
            moves = along != 0 or side != 0
            lava = _B["lava"]
            if (
                moves
                and SNEAK not in pressed
                and (
                    self.tiles[self.here + self.offsets[d]] == lava
                    or (
                        self.skill.sneak_near_lava
                        and any(self.tiles[self.here + o] == lava for o in self.offsets)
                    )
                )
            ):
                pressed = pressed + (SNEAK,)
        pitch = max(-90.0, min(90.0, self.rng.gauss(0.0, self.skill.pitch_std)))
        return pressed, pitch, yaw, enum, value


_ENUM_NAMES = tuple(T.ENUMS)


def play_episode(
    task: str, world_seed: int, skill_seed: int, obf_key: int = 0, texture_key: int = 0
) -> Episode:
    """Play one demonstration of ``task`` ("Treechop" or "ObtainDiamond") in world ``world_seed``:
    the world ``gymnasium.make(f"mineworld/{task}VectorObf-v0", obf_key=...,
    texture_key=...).reset(seed=world_seed)`` makes. Same arguments, same episode."""
    if task not in ("Treechop", "ObtainDiamond"):
        raise ValueError(f"task={task!r} is not 'Treechop' or 'ObtainDiamond'")
    batch = MineBatch(1, task, True, obf_key, texture_key, None, None, None)
    batch.reseed(world_seed)
    batch.reset(np.zeros(1, dtype=np.int64))
    world = batch.world
    rng = random.Random(skill_seed)
    skill = draw_skill(rng, task)
    player = Player(world, task, skill, rng)

    limit = world.task.max_episode_steps
    keys = np.zeros((limit, len(T.KEYS)), dtype=bool)
    camera = np.zeros((limit, 2), dtype=np.float32)
    enums = {name: np.zeros(limit, dtype=np.int64) for name in _ENUM_NAMES}
    reward = np.zeros(limit, dtype=np.float32)
    inventory = np.zeros((limit + 1, T.N_ITEMS), dtype=np.int64)
    inventory[0] = world.inventory[0]
    mainhand, damage = np.zeros(limit + 1, dtype=np.int64), np.zeros(limit + 1, dtype=np.int64)
    mainhand[0], damage[0] = world.mainhand[0], world.tool_damage[0, world.mainhand[0]]
    obs = batch.observe()
    povs, vectors = [obs["pov"]], [obs["vector"]]
    rewarded = [_I[name] for name in REWARD_ITEMS]
    seen = [inventory[0, i] > 0 for i in rewarded]
    last_new, quit_early, n = 0, False, 0
    while n < limit:
        if n == skill.quit_step or n - last_new > skill.patience:
            quit_early = True  # the human gives up (bored, or stuck)
            break
        pressed, pitch, yaw, enum, value = player.act()
        keys[n, list(pressed)] = True
        camera[n] = pitch, yaw
        if enum is not None:
            enums[enum][n] = value
        raw = RawActions(
            keys[n : n + 1], camera[n : n + 1], **{k: v[n : n + 1] for k, v in enums.items()}
        )
        r, terminated, truncated = world.step(raw)
        reward[n] = r[0]
        inventory[n + 1] = world.inventory[0]
        mainhand[n + 1], damage[n + 1] = world.mainhand[0], world.tool_damage[0, world.mainhand[0]]
        obs = batch.observe()
        povs.append(obs["pov"])
        vectors.append(obs["vector"])
        n += 1
        counts = inventory[n]
        for j, i in enumerate(rewarded):
            if (
                not seen[j]
                and counts[i] > 0
                or task == "Treechop"
                and j == 0
                and counts[i] > inventory[n - 1, i]
            ):
                seen[j] = True
                last_new = n
        if terminated[0] or truncated[0]:
            break

    actions = RawActions(keys[:n], camera[:n], **{k: v[:n] for k, v in enums.items()})
    gained = np.maximum(np.diff(inventory[: n + 1], axis=0), 0)
    if task == "Treechop":
        rewards = {"Treechop": reward[:n].copy()}
        success = bool(inventory[n, _I["log"]] >= world.task.logs_to_finish)
    else:  # the dense env pays value x increase: the same sum rules._reward makes
        rewards = {
            "ObtainDiamond": reward[:n].copy(),
            "ObtainDiamondDense": (gained * T.REWARD).sum(axis=1).astype(np.float32),
        }
        success = bool(inventory[n, _I["diamond"]] > 0)
    items = {}
    for name in REWARD_ITEMS:
        rose = np.flatnonzero(gained[:, _I[name]] > 0)
        items[name] = int(rose[0]) if rose.size else -1
    meta = {
        "task": task,
        "world_seed": int(world_seed),
        "skill_seed": int(skill_seed),
        "obf_key": int(obf_key),
        "texture_key": int(texture_key),
        "skill": asdict(skill),
        "items": items,
        "steps": n,
        "quit_early": quit_early,
    }
    raw_state = {
        "inventory": inventory[: n + 1, : T.N_INVENTORY],
        "mainhand": mainhand[: n + 1],
        "damage": damage[: n + 1],
    }
    return Episode(
        pov=np.concatenate(povs),
        obs_vector=np.concatenate(vectors),
        action_vector=batch.obfuscator.encode_action(actions),
        rewards=rewards,
        success=success,
        meta=meta,
        raw_actions=actions,
        raw_state=raw_state,
    )


def _summary(args: tuple[str, int, int]) -> dict:
    task, world_seed, skill_seed = args
    start = time.process_time()  # CPU time: the machine may be shared
    ep = play_episode(task, world_seed, skill_seed)
    return {**ep.meta, "success": ep.success, "seconds": time.process_time() - start}


PROG = "python -m mineworld.demonstrator"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Play scripted demonstrations and print how they went.",
        formatter_class=cli.HelpFormatter,
    )
    parser.add_argument(
        "--task",
        default="ObtainDiamond",
        choices=("ObtainDiamond", "Treechop"),
        help="the demonstrated task",
    )
    parser.add_argument(
        "--episodes", type=cli.positive_int, default=100, help="demonstrations to play"
    )
    parser.add_argument(
        "--workers", type=cli.positive_int, default=2, help="worker processes (1: in this one)"
    )
    parser.add_argument(
        "--seed",
        type=cli.seed,
        default=0,
        help="episode i plays world seed+i with skill seed+i+10**6",
    )
    cli.add_debug_flag(parser)
    cli.run(report, parser.parse_args(argv), PROG)


def report(args: argparse.Namespace) -> None:
    jobs = [(args.task, args.seed + i, args.seed + i + 10**6) for i in range(args.episodes)]
    start = time.perf_counter()
    if args.workers > 1:
        import multiprocessing

        with multiprocessing.Pool(args.workers) as pool:
            results = pool.map(_summary, jobs, chunksize=1)
    else:
        results = [_summary(job) for job in jobs]
    wall = time.perf_counter() - start
    steps = np.array([r["steps"] for r in results])
    print(f"{args.task}: {len(results)} episodes, {args.workers} workers, {wall:.1f} s")
    for name in REWARD_ITEMS:
        firsts = np.array([r["items"][name] for r in results])
        got = firsts >= 0
        when = f"median first step {int(np.median(firsts[got]))}" if got.any() else ""
        print(f"  {name:15s} {got.mean():6.1%}  {when}")
    success = np.array([r["success"] for r in results])
    print(
        f"success {success.mean():.1%}  quit early "
        f"{np.mean([r['quit_early'] for r in results]):.1%}"
    )
    print(
        f"median length {int(np.median(steps))} (successes "
        f"{int(np.median(steps[success])) if success.any() else '-'})"
    )
    print(
        f"steps/s per process (CPU time) {steps.sum() / sum(r['seconds'] for r in results):.0f}, "
        f"overall (wall) {steps.sum() / wall:.0f}"
    )


if __name__ == "__main__":
    main()
