"""The game's rules one by one, on small hand-edited scenes stepped through ``WorldBatch.step``.

Expected numbers (recipe yields, reward values, episode lengths) are written out from the spec
rather than read from ``mineworld.items``, so a wrong table fails here.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mineworld import items as T
from mineworld.rules import TASKS, RawActions, WorldBatch
from mineworld.worldgen import PAD, WorldParams, generate

NORTH, EAST, SOUTH, WEST = range(4)
B = T.BLOCK


def scene(
    task: str = "ObtainDiamond", n: int = 1, max_episode_steps: int | None = None
) -> WorldBatch:
    """Worlds reset from seeds 0..n-1, then a 9x9 grass clearing around the agent at the map centre,
    facing north, with an empty inventory and an empty hand."""
    spec = TASKS[task]
    if max_episode_steps is not None:
        spec = dataclasses.replace(spec, max_episode_steps=max_episode_steps)
    world = WorldBatch(n, spec)
    world.reset_worlds(np.arange(n), np.arange(n))
    c = world.tiles.shape[1] // 2
    world.tiles[:, c - 4 : c + 5, c - 4 : c + 5] = B["grass"]
    world.tree_logs[:] = 0
    world.pos[:] = c
    world.facing[:] = NORTH
    world.inventory[:] = 0
    world.obtained[:] = False
    world.mainhand[:] = T.HAND["none"]
    return world


def act(n: int = 1, yaw: float = 0.0, pitch: float = 0.0, **kw) -> RawActions:
    """Raw actions for n worlds: keys by name (``attack=True``), enums by value name
    (``craft="planks"``)."""
    a = RawActions.noop(n)
    a.camera[:] = (pitch, yaw)
    for name, value in kw.items():
        if name in T.KEY:
            a.keys[:, T.KEY[name]] = value
        else:
            getattr(a, name)[:] = T.ENUMS[name].index(value)
    return a


def inv(world: WorldBatch, row: int = 0) -> dict[str, int]:
    """Non-zero counts of one world's inventory."""
    return {name: int(n) for name, n in zip(T.ITEMS, world.inventory[row]) if n}


def give(world: WorldBatch, **counts: int) -> None:
    for name, n in counts.items():
        world.inventory[:, T.ITEM[name]] = n


def front(world: WorldBatch) -> tuple[int, int]:
    y, x = world.faced()[0]
    return int(y), int(x)


def set_front(world: WorldBatch, block: str, logs: int = 0) -> None:
    world.tiles[(0, *front(world))] = B[block]
    world.tree_logs[(0, *front(world))] = logs


def attack(world: WorldBatch, steps: int) -> np.ndarray:
    """Hold attack for ``steps`` steps; the rewards."""
    return np.array([world.step(act(attack=True))[0][0] for _ in range(steps)])


# ------------------------------------------------------------------------------------- movement
def test_camera_yaw_turns_ninety_degrees_past_threshold_and_pitch_is_accepted():
    world = scene()
    for yaw, pitch, expected in [
        (15.0, 0, EAST),
        (14.9, 0, EAST),
        (180.0, 0, SOUTH),
        (-15.0, 0, EAST),
        (-180.0, 0, NORTH),
        (0.0, 90.0, NORTH),
        (0.0, -180.0, NORTH),
        (-40.0, 40.0, WEST),
    ]:
        world.step(act(yaw=yaw, pitch=pitch))
        assert world.facing[0] == expected, (yaw, pitch)


@pytest.mark.parametrize(
    "facing,key,delta",
    [
        (NORTH, "forward", (-1, 0)),
        (NORTH, "back", (1, 0)),
        (NORTH, "left", (0, -1)),
        (NORTH, "right", (0, 1)),
        (EAST, "forward", (0, 1)),
        (EAST, "back", (0, -1)),
        (EAST, "left", (-1, 0)),
        (EAST, "right", (1, 0)),
        (SOUTH, "forward", (1, 0)),
        (WEST, "forward", (0, -1)),
        (WEST, "right", (-1, 0)),
    ],
)
def test_movement_is_relative_to_facing(facing, key, delta):
    world = scene()
    world.facing[:] = facing
    start = world.pos[0].copy()
    world.step(act(**{key: True}))
    assert tuple(world.pos[0] - start) == delta
    assert world.facing[0] == facing  # moving never turns


def test_solid_blocks_stop_movement_and_jump_sprint_sneak_alone_do_not_move():
    world = scene()
    start = world.pos[0].copy()
    for block in ("stone", "tree", "crafting_table", "bedrock"):
        set_front(world, block, logs=3)
        world.step(act(forward=True))
        assert (world.pos[0] == start).all(), block
    set_front(world, "grass")
    world.step(act(jump=True, sprint=True, sneak=True))
    assert (world.pos[0] == start).all()


def test_water_is_slow():
    world = scene()
    y, x = world.pos[0]
    world.tiles[0, y - 4 : y + 1, x] = B["water"]  # a channel north, the agent standing in it
    world.step(act())  # the water rule keys on the step count; start the walk on an odd count
    for _ in range(4):
        world.step(act(forward=True))
    assert world.pos[0, 0] == y - 2  # half speed in water
    world.tiles[0, y - 4 : y + 1, x] = B["grass"]
    world.pos[0] = (y, x)
    for _ in range(4):
        world.step(act(forward=True))
    assert world.pos[0, 0] == y - 4  # full speed on land


def test_walking_into_lava_kills_and_terminates_but_sneaking_stops_at_the_edge():
    world = scene()
    set_front(world, "lava")
    start = world.pos[0].copy()
    _, terminated, truncated = world.step(act(forward=True, sneak=True))
    assert (world.pos[0] == start).all() and not terminated[0] and not world.dead[0]
    _, terminated, truncated = world.step(act(forward=True))
    assert world.dead[0] and terminated[0] and not truncated[0]


# ------------------------------------------------------------------------------------- mining
# Spec: trees by hand (any tool helps, axes most); stone and coal need a wooden pickaxe or better,
# iron ore a stone pickaxe, diamond an iron pickaxe.
REQUIRED_PICK = {"stone": 1, "coal_ore": 1, "iron_ore": 2, "diamond_ore": 3}
PICK_TIER = {"wooden_pickaxe": 1, "stone_pickaxe": 2, "iron_pickaxe": 3}
DROPS = {
    "stone": "cobblestone",
    "coal_ore": "coal",
    "iron_ore": "iron_ore",
    "diamond_ore": "diamond",
}
HANDS = (
    "none",
    "air",
    "wooden_axe",
    "wooden_pickaxe",
    "stone_axe",
    "stone_pickaxe",
    "iron_axe",
    "iron_pickaxe",
)


def equipped(hand: str, task: str = "ObtainDiamond") -> WorldBatch:
    world = scene(task)
    if hand in T.TOOLS:
        give(world, **{hand: 1})
    world.mainhand[:] = T.HAND[hand]
    return world


@pytest.mark.parametrize("block", sorted(REQUIRED_PICK))
@pytest.mark.parametrize("hand", HANDS)
def test_ores_and_stone_need_the_right_pickaxe(block, hand):
    world = equipped(hand)
    set_front(world, block)
    hits = int(T.BREAK_HITS[B[block], T.HAND[hand]])
    if PICK_TIER.get(hand, 0) < REQUIRED_PICK[block]:
        attack(world, 30)
        assert world.tiles[(0, *front(world))] == B[block] and DROPS[block] not in inv(world)
        return
    assert 1 <= hits <= 10
    attack(world, hits - 1)
    assert world.tiles[(0, *front(world))] == B[block] and DROPS[block] not in inv(world)
    attack(world, 1)
    assert inv(world).get(DROPS[block]) == 1
    assert world.tiles[(0, *front(world))] == B["path"]  # a mined tile leaves an open tunnel floor


def test_better_tools_mine_faster():
    for block in REQUIRED_PICK:
        hits = [
            T.BREAK_HITS[B[block], T.HAND[p]]
            for p in PICK_TIER
            if PICK_TIER[p] >= REQUIRED_PICK[block]
        ]
        assert hits == sorted(hits, reverse=True) and (len(hits) == 1 or hits[0] > hits[-1]), block
    tree = [
        T.BREAK_HITS[B["tree"], T.HAND[h]] for h in ("air", "wooden_axe", "stone_axe", "iron_axe")
    ]
    assert tree == sorted(tree, reverse=True) and tree[0] > tree[-1]


def test_trees_yield_several_logs_before_vanishing():
    world = equipped("iron_axe", "Treechop")
    set_front(world, "tree", logs=3)
    hits = int(T.BREAK_HITS[B["tree"], T.HAND["iron_axe"]])
    for n in (1, 2):
        attack(world, hits)
        assert inv(world)["log"] == n and world.tiles[(0, *front(world))] == B["tree"]
    attack(world, hits)
    assert inv(world)["log"] == 3 and world.tiles[(0, *front(world))] == B["grass"]
    attack(world, 3 * hits)  # grass cannot be mined
    assert inv(world)["log"] == 3


def test_mining_progress_resets_when_attack_is_released_or_the_target_changes():
    world = equipped("air")
    set_front(world, "tree", logs=5)
    hits = int(T.BREAK_HITS[B["tree"], T.HAND["air"]])
    assert hits >= 2
    attack(world, hits - 1)
    world.step(act())  # released
    attack(world, hits - 1)
    assert "log" not in inv(world)
    world.step(act(attack=True, yaw=90))  # turned away mid-dig
    world.step(act(attack=True, yaw=-90))  # and back: starts over
    attack(world, hits - 2)
    assert "log" not in inv(world)
    attack(world, 1)
    assert inv(world)["log"] == 1


def test_mining_progress_resets_when_the_tool_or_the_block_changes():
    world = equipped("air")
    give(world, wooden_pickaxe=1, dirt=1)
    set_front(world, "stone")
    attack(world, 10)  # bare hands do nothing to stone, and must not bank progress for the pickaxe
    hits = int(T.BREAK_HITS[B["stone"], T.HAND["wooden_pickaxe"]])
    world.step(act(attack=True, equip="wooden_pickaxe"))
    attack(world, hits - 2)
    assert "cobblestone" not in inv(world)
    attack(world, 1)
    assert inv(world)["cobblestone"] == 1
    # Hits on open ground do not count towards a block placed there.
    attack(world, 5)
    world.step(act(attack=True, place="dirt"))
    assert world.tiles[(0, *front(world))] == B["dirt"] and "dirt" not in inv(world)
    attack(world, int(T.BREAK_HITS[B["dirt"], T.HAND["wooden_pickaxe"]]))
    assert inv(world)["dirt"] == 1


def test_tools_wear_out_with_minecraft_durability():
    assert dict(zip(T.TOOLS, T.MAX_DAMAGE[2:8])) == {
        "wooden_axe": 59,
        "wooden_pickaxe": 59,
        "stone_axe": 131,
        "stone_pickaxe": 131,
        "iron_axe": 250,
        "iron_pickaxe": 250,
    }
    world = equipped("wooden_pickaxe")
    hand, hits = T.HAND["wooden_pickaxe"], int(T.BREAK_HITS[B["stone"], T.HAND["wooden_pickaxe"]])
    world.tool_damage[0, hand] = 57
    set_front(world, "stone")
    attack(world, hits)
    assert world.tool_damage[0, hand] == 58 and inv(world)["wooden_pickaxe"] == 1
    set_front(world, "stone")
    attack(world, hits)  # the 59th use breaks it
    assert "wooden_pickaxe" not in inv(world) and world.mainhand[0] == T.HAND["air"]
    assert world.tool_damage[0, hand] == 0 and inv(world)["cobblestone"] == 2
    # With a spare, the next copy comes into the hand fresh.
    world = equipped("wooden_pickaxe")
    give(world, wooden_pickaxe=2)
    world.tool_damage[0, hand] = 58
    set_front(world, "stone")
    attack(world, hits)
    assert (
        inv(world)["wooden_pickaxe"] == 1
        and world.mainhand[0] == hand
        and world.tool_damage[0, hand] == 0
    )


def test_equip_needs_the_tool_and_air_empties_the_hand():
    world = scene()
    world.step(act(equip="stone_pickaxe"))
    assert world.mainhand[0] == T.HAND["none"]
    give(world, stone_pickaxe=1)
    world.step(act(equip="stone_pickaxe"))
    assert world.mainhand[0] == T.HAND["stone_pickaxe"]
    world.step(act(equip="none"))  # "none" is a no-op, not an unequip
    assert world.mainhand[0] == T.HAND["stone_pickaxe"]
    world.step(act(equip="air"))
    assert world.mainhand[0] == T.HAND["air"]


# ------------------------------------------------------------------------------------- recipes
@pytest.mark.parametrize(
    "option,before,after",
    [
        ("planks", {"log": 1}, {"planks": 4}),
        ("stick", {"planks": 2}, {"stick": 4}),
        ("crafting_table", {"planks": 4}, {"crafting_table": 1}),
        ("torch", {"stick": 1, "coal": 1}, {"torch": 4}),
        ("planks", {"log": 3, "stick": 1}, {"log": 2, "planks": 4, "stick": 1}),
        ("stick", {"planks": 1}, {"planks": 1}),  # not enough: nothing happens
        ("crafting_table", {"planks": 3}, {"planks": 3}),
        ("torch", {"stick": 1}, {"stick": 1}),
    ],
)
def test_craft_anywhere(option, before, after):
    world = scene()
    give(world, **before)
    world.step(act(craft=option))
    assert inv(world) == after


TOOL_COSTS = {
    f"{tier}_{kind}": {material: 3, "stick": 2}
    for tier, material in (("wooden", "planks"), ("stone", "cobblestone"), ("iron", "iron_ingot"))
    for kind in ("axe", "pickaxe")
}


@pytest.mark.parametrize("tool", sorted(TOOL_COSTS))
def test_nearby_craft_tools_need_a_table_within_two_tiles(tool):
    world = scene()
    y, x = world.pos[0]
    give(world, **{k: v + 1 for k, v in TOOL_COSTS[tool].items()})
    world.step(act(nearbyCraft=tool))
    assert tool not in inv(world)  # no table
    world.tiles[0, y + 3, x - 3] = B["crafting_table"]  # 3 tiles away: too far
    world.step(act(nearbyCraft=tool))
    assert tool not in inv(world)
    world.tiles[0, y + 2, x - 2] = B["crafting_table"]
    world.step(act(nearbyCraft=tool))
    assert inv(world) == {**{k: 1 for k in TOOL_COSTS[tool]}, tool: 1}
    world.step(act(nearbyCraft=tool))  # one of each ingredient left: not enough
    assert inv(world) == {**{k: 1 for k in TOOL_COSTS[tool]}, tool: 1}


def test_nearby_craft_furnace_from_eight_cobblestone():
    world = scene()
    y, x = world.pos[0]
    world.tiles[0, y - 1, x + 1] = B["crafting_table"]
    give(world, cobblestone=7)
    world.step(act(nearbyCraft="furnace"))
    assert inv(world) == {"cobblestone": 7}
    give(world, cobblestone=9)
    world.step(act(nearbyCraft="furnace"))
    assert inv(world) == {"cobblestone": 1, "furnace": 1}


@pytest.mark.parametrize(
    "before,after",
    [
        ({"iron_ore": 1, "coal": 1}, {"iron_ingot": 1}),
        ({"iron_ore": 1, "planks": 1}, {"iron_ingot": 1}),  # planks are fuel too
        # coal is burnt first
        ({"iron_ore": 1, "coal": 1, "planks": 1}, {"iron_ingot": 1, "planks": 1}),
        ({"iron_ore": 1}, {"iron_ore": 1}),  # no fuel
        ({"coal": 1, "planks": 1}, {"coal": 1, "planks": 1}),  # no ore
    ],
)
def test_smelt_iron_needs_a_furnace_and_fuel(before, after):
    world = scene()
    give(world, **before)
    world.step(act(nearbySmelt="iron_ingot"))
    assert inv(world) == before  # no furnace
    y, x = world.pos[0]
    world.tiles[0, y + 2, x] = B["furnace"]
    world.step(act(nearbySmelt="iron_ingot"))
    assert inv(world) == after


def test_smelt_coal_from_a_log():
    world = scene()
    y, x = world.pos[0]
    world.tiles[0, y, x + 1] = B["furnace"]
    give(world, log=1, planks=1)
    world.step(act(nearbySmelt="coal"))
    assert inv(world) == {"coal": 1}


# ------------------------------------------------------------------------------------- placing
def test_place_puts_the_block_on_the_faced_tile():
    for option in ("dirt", "stone", "cobblestone", "crafting_table", "furnace", "torch"):
        world = scene()
        world.step(act(place=option))  # nothing to place
        assert world.tiles[(0, *front(world))] == B["grass"]
        give(world, **{option: 2})
        world.step(act(place=option))
        assert world.tiles[(0, *front(world))] == B[option] and inv(world) == {option: 1}, option


def test_place_falls_back_to_the_first_free_neighbour():
    world = scene()
    y, x = world.pos[0]
    give(world, crafting_table=5)
    world.tiles[0, y - 1, x] = B["stone"]  # front (north) blocked
    world.step(act(place="crafting_table"))
    assert world.tiles[0, y, x - 1] == B["crafting_table"]  # left
    world.step(act(place="crafting_table"))
    assert world.tiles[0, y, x + 1] == B["crafting_table"]  # right
    world.tiles[0, y + 1, x] = B["water"]  # cannot build on water
    world.step(act(place="crafting_table"))
    assert world.tiles[0, y + 1, x] == B["water"] and inv(world) == {"crafting_table": 3}
    world.tiles[0, y + 1, x] = B["sand"]
    world.step(act(place="crafting_table"))
    assert world.tiles[0, y + 1, x] == B["crafting_table"] and inv(world) == {"crafting_table": 2}


# ------------------------------------------------------------------------------------- rewards
VALUES = {
    "log": 1,
    "planks": 2,
    "stick": 4,
    "crafting_table": 4,
    "wooden_pickaxe": 8,
    "cobblestone": 16,
    "furnace": 32,
    "stone_pickaxe": 32,
    "iron_ore": 64,
    "iron_ingot": 128,
    "iron_pickaxe": 256,
    "diamond": 1024,
}


def speedrun(task: str) -> list[tuple[str, float, bool]]:
    """Play the whole tech tree in a hand-made scene; per step (what was done, reward,
    terminated)."""
    world = scene(task)
    steps: list[tuple[str, float, bool]] = []

    def do(label: str, n: int = 1, **kw) -> None:
        for _ in range(n):
            reward, terminated, _ = world.step(act(**kw))
            steps.append((label, float(reward[0]), bool(terminated[0])))

    def mine(block: str, n: int, logs: int = 0) -> None:
        for _ in range(n):
            set_front(world, block, logs)
            hits = int(T.BREAK_HITS[B[block], world.mainhand[0]])
            do(block, hits, attack=True)

    world.tiles[(0, *front(world))] = B["tree"]
    world.tree_logs[(0, *front(world))] = 3
    hits = int(T.BREAK_HITS[B["tree"], T.HAND["none"]])
    do("tree", 3 * hits, attack=True)  # 3 logs, then the tree is gone
    do("planks", 3, craft="planks")  # 12 planks
    do("stick", 2, craft="stick")  # 8 planks, 8 sticks
    do("crafting_table", craft="crafting_table")  # 4 planks
    do("place_table", place="crafting_table")  # north of the agent
    do("wooden_pickaxe", nearbyCraft="wooden_pickaxe")  # 1 plank, 6 sticks
    do("equip", equip="wooden_pickaxe")
    do("turn", yaw=90)  # face east
    mine("stone", 11)
    do("stone_pickaxe", nearbyCraft="stone_pickaxe")
    do("furnace", nearbyCraft="furnace")
    do("place_furnace", place="furnace")  # east
    do("turn", yaw=90)  # face south
    do("equip", equip="stone_pickaxe")
    mine("coal_ore", 3)
    mine("iron_ore", 3)
    do("iron_ingot", 3, nearbySmelt="iron_ingot")
    do("iron_pickaxe", nearbyCraft="iron_pickaxe")
    do("equip", equip="iron_pickaxe")
    mine("diamond_ore", 1)
    assert inv(world) == {
        "planks": 1,
        "stick": 2,
        "wooden_pickaxe": 1,
        "stone_pickaxe": 1,
        "iron_pickaxe": 1,
        "diamond": 1,
    }
    return steps


def test_sparse_reward_pays_each_item_once_and_the_full_tech_tree_scores_1571():
    steps = speedrun("ObtainDiamond")
    rewards = [r for _, r, _ in steps]
    paid = [r for r in rewards if r]
    assert sorted(paid) == sorted(VALUES.values())  # each item's value exactly once
    assert sum(rewards) == 1571 == T.MAX_SCORE
    # the diamond ends the episode
    assert [t for *_, t in steps] == [False] * (len(steps) - 1) + [True]
    label, reward, _ = steps[-1]
    assert label == "diamond_ore" and reward == 1024


def test_dense_reward_pays_value_times_quantity_every_time():
    steps = speedrun("ObtainDiamondDense")
    by_label: dict[str, float] = {}
    for label, reward, _ in steps:
        by_label[label] = by_label.get(label, 0.0) + reward
    assert by_label == {
        "tree": 3 * 1,
        "planks": 3 * 4 * 2,
        "stick": 2 * 4 * 4,
        "crafting_table": 4,
        "place_table": 0,
        "wooden_pickaxe": 8,
        "equip": 0,
        "turn": 0,
        "stone": 11 * 16,
        "stone_pickaxe": 32,
        "furnace": 32,
        "place_furnace": 0,
        "coal_ore": 0,
        "iron_ore": 3 * 64,
        "iron_ingot": 3 * 128,
        "iron_pickaxe": 256,
        "diamond_ore": 1024,
    }
    assert steps[-1][2]


def test_sparse_reward_skips_items_held_at_the_start():
    world = scene()
    world.reset_worlds(np.array([0]), np.array([3]), inventory={"log": 2, "planks": 1})
    world.step(act(craft="planks"))  # more planks: already obtained at the start
    assert inv(world)["planks"] == 5
    reward, *_ = world.step(act(craft="stick"))
    assert reward[0] == 4


def test_treechop_pays_one_per_log_and_ends_at_64_logs():
    spec = TASKS["Treechop"]
    assert spec.max_episode_steps == 2000 and spec.logs_to_finish == 64
    world = WorldBatch(1, spec)
    world.reset_worlds(np.array([0]), np.array([0]))
    assert world.mainhand[0] == T.HAND["iron_axe"] and inv(world) == {"iron_axe": 1}
    give(world, log=62)
    set_front(world, "tree", logs=5)
    hits = int(T.BREAK_HITS[B["tree"], T.HAND["iron_axe"]])
    rewards, ends = [], []
    for _ in range(2 * hits):
        reward, terminated, _ = world.step(act(attack=True))
        rewards.append(reward[0])
        ends.append(terminated[0])
    assert sum(rewards) == 2 and max(rewards) == 1
    assert ends == [False] * (2 * hits - 1) + [True]


# ------------------------------------------------------------------------------------- episode ends
def test_episode_lengths_from_the_spec():
    assert (
        TASKS["ObtainDiamond"].max_episode_steps
        == 6000
        == TASKS["ObtainDiamondDense"].max_episode_steps
    )


def test_truncation_at_max_episode_steps_and_termination_wins_ties():
    world = scene(max_episode_steps=5)
    for _ in range(4):
        _, terminated, truncated = world.step(act())
        assert not terminated[0] and not truncated[0]
    _, terminated, truncated = world.step(act())
    assert truncated[0] and not terminated[0]
    world = scene(max_episode_steps=5)
    give(world, iron_pickaxe=1)
    world.mainhand[:] = T.HAND["iron_pickaxe"]
    set_front(world, "diamond_ore")
    hits = int(T.BREAK_HITS[B["diamond_ore"], T.HAND["iron_pickaxe"]])
    world.steps[:] = 5 - hits
    for _ in range(hits):
        _, terminated, truncated = world.step(act(attack=True))
    assert terminated[0] and not truncated[0] and world.steps[0] == 5


# ------------------------------------------------------------------------------------- worlds
def test_worldgen_is_seeded_and_every_world_has_the_tech_tree():
    params = WorldParams()
    a, b = generate(7, params), generate(7, params)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(generate(8, params)[0], a[0])
    for seed in range(5):
        tiles, logs, spawn = generate(seed, params)
        assert tiles.shape == (params.size + 2 * PAD,) * 2
        counts = np.bincount(tiles.ravel(), minlength=T.N_BLOCKS)
        for block in ("tree", "water", "stone", "coal_ore", "iron_ore", "diamond_ore"):
            assert counts[B[block]] > 0, (seed, block)
        assert (logs[tiles == B["tree"]] >= 1).all()
        assert tiles[spawn] in (B["grass"], B["sand"], B["water"])
        assert (tiles[:PAD] == B["bedrock"]).all() and (tiles[:, -PAD:] == B["bedrock"]).all()


def test_same_seed_same_world_and_trajectory():
    rng = np.random.default_rng(0)
    n, steps = 4, 200
    actions = [random_actions(rng, n) for _ in range(steps)]
    runs = []
    for _ in range(2):
        world = WorldBatch(n, TASKS["ObtainDiamond"])
        world.reset_worlds(np.arange(n), np.arange(100, 100 + n))
        out = [world.step(a) for a in actions]
        runs.append((world.tiles.copy(), world.pos.copy(), world.inventory.copy(), out))
    (t0, p0, i0, o0), (t1, p1, i1, o1) = runs
    assert np.array_equal(t0, t1) and np.array_equal(p0, p1) and np.array_equal(i0, i1)
    assert all(np.array_equal(x, y) for a, b in zip(o0, o1) for x, y in zip(a, b))


def random_actions(rng: np.random.Generator, n: int) -> RawActions:
    return RawActions(
        keys=rng.random((n, len(T.KEYS))) < 0.4,
        camera=rng.uniform(-180, 180, (n, 2)).astype(np.float32) * (rng.random((n, 1)) < 0.2),
        **{k: rng.integers(0, len(v), n) * (rng.random(n) < 0.3) for k, v in T.ENUMS.items()},
    )


def test_fuzzed_actions_keep_invariants():
    """Random raw actions with a rich start inventory: counts stay in range, agents stand on
    walkable tiles, tools held are owned, and the sparse reward pays each item at most once (its
    total is the value of what was newly obtained)."""
    n, rng = 16, np.random.default_rng(1)
    world = WorldBatch(n, TASKS["ObtainDiamond"])
    start = {
        "log": 5,
        "planks": 6,
        "stick": 4,
        "cobblestone": 9,
        "coal": 2,
        "iron_ore": 2,
        "dirt": 3,
        "crafting_table": 1,
        "furnace": 1,
        "torch": 2,
        "stone": 2,
        "wooden_pickaxe": 1,
    }
    world.reset_worlds(np.arange(n), np.arange(n), inventory=start, equipped="wooden_pickaxe")
    at_start = world.obtained.copy()
    total = np.zeros(n)
    for _ in range(400):
        reward, _, _ = world.step(random_actions(rng, n))
        total += reward
        assert (world.inventory >= 0).all() and (world.inventory <= T.MAX_COUNT).all()
        assert T.WALKABLE[world.tiles[np.arange(n), world.pos[:, 0], world.pos[:, 1]]].all()
        held = T.MAINHAND_ITEM[world.mainhand]
        assert ((held < 0) | (world.inventory[np.arange(n), np.maximum(held, 0)] > 0)).all()
        assert ((world.tool_damage >= 0) & (world.tool_damage < T.MAX_DAMAGE.clip(1))).all()
    assert np.array_equal(total, (world.obtained & ~at_start) @ T.REWARD)
    assert world.inventory.sum() > 0 and total.max() > 0  # the fuzz did exercise crafting


def test_block_rules_are_named_records_compiled_into_the_tables():
    from mineworld.items import BLOCK, BLOCK_RULES, BREAK_HITS, DROP, HAND, ITEM, LEAVES, WALKABLE

    rules = {b.name: b for b in BLOCK_RULES}
    # "any": every other hand
    assert BREAK_HITS[BLOCK["tree"], HAND["none"]] == rules["tree"].hits["any"] == 6
    assert BREAK_HITS[BLOCK["tree"], HAND["stone_axe"]] == 3
    assert (
        BREAK_HITS[BLOCK["iron_ore"], HAND["wooden_pickaxe"]]
        == 0
        < BREAK_HITS[BLOCK["iron_ore"], HAND["stone_pickaxe"]]
    )
    assert (BREAK_HITS[BLOCK["bedrock"]] == 0).all() and DROP[BLOCK["bedrock"]] == -1
    assert DROP[BLOCK["stone"]] == ITEM["cobblestone"] and LEAVES[BLOCK["stone"]] == BLOCK["path"]
    # a block that can be broken drops something and leaves something else
    for i, block in enumerate(BLOCK_RULES):
        assert bool(block.hits) == (DROP[i] >= 0) == (LEAVES[i] != i), block.name
        assert WALKABLE[i] == block.walkable
