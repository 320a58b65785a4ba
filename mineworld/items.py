"""Names, recipes, block and tool tables: the rules of the game as data.

Everything the step logic needs is a numpy table indexed by item, block or action-enum id, so a rule
change is a table edit, not a code edit. Names and enum orders follow MineRL's ObtainDiamond spaces.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# MineRL's 18 ObtainDiamond inventory items (alphabetical, as MineRL lists them). Diamond is not
# observable in MineRL's inventory (the episode ends when it is mined), so it is an internal 19th
# column.
INVENTORY_ITEMS = (
    "coal",
    "cobblestone",
    "crafting_table",
    "dirt",
    "furnace",
    "iron_axe",
    "iron_ingot",
    "iron_ore",
    "iron_pickaxe",
    "log",
    "planks",
    "stick",
    "stone",
    "stone_axe",
    "stone_pickaxe",
    "torch",
    "wooden_axe",
    "wooden_pickaxe",
)
ITEMS = INVENTORY_ITEMS + ("diamond",)
ITEM = {name: i for i, name in enumerate(ITEMS)}
N_ITEMS = len(ITEMS)
N_INVENTORY = len(INVENTORY_ITEMS)
MAX_COUNT = 2304  # 36 slots x 64, MineRL's inventory Box high

# Raw action space, MineRL's order.
KEYS = ("forward", "back", "left", "right", "jump", "sneak", "sprint", "attack")
KEY = {name: i for i, name in enumerate(KEYS)}
CRAFT = ("none", "torch", "stick", "planks", "crafting_table")
EQUIP = (
    "none",
    "air",
    "wooden_axe",
    "wooden_pickaxe",
    "stone_axe",
    "stone_pickaxe",
    "iron_axe",
    "iron_pickaxe",
)
NEARBY_CRAFT = (
    "none",
    "wooden_axe",
    "wooden_pickaxe",
    "stone_axe",
    "stone_pickaxe",
    "iron_axe",
    "iron_pickaxe",
    "furnace",
)
NEARBY_SMELT = ("none", "iron_ingot", "coal")
PLACE = ("none", "dirt", "stone", "cobblestone", "crafting_table", "furnace", "torch")
ENUMS = {
    "craft": CRAFT,
    "equip": EQUIP,
    "nearbyCraft": NEARBY_CRAFT,
    "nearbySmelt": NEARBY_SMELT,
    "place": PLACE,
}
CAMERA_TURN_DEGREES = 15.0  # |yaw| at or above this turns the agent 90 degrees

# equipped_items.mainhand.type, MineRL's values.
MAINHAND = (
    "none",
    "air",
    "wooden_axe",
    "wooden_pickaxe",
    "stone_axe",
    "stone_pickaxe",
    "iron_axe",
    "iron_pickaxe",
    "other",
)
HAND = {name: i for i, name in enumerate(MAINHAND)}
TOOLS = MAINHAND[2:8]
# Per mainhand type: the inventory item it is, its durability (Minecraft's), pickaxe tier and axe
# tier.
MAINHAND_ITEM = np.array([-1, -1] + [ITEM[t] for t in TOOLS] + [-1], dtype=np.int64)
MAX_DAMAGE = np.array([0, 0, 59, 59, 131, 131, 250, 250, 0], dtype=np.int64)
PICK_TIER = np.array([0, 0, 0, 1, 0, 2, 0, 3, 0], dtype=np.int64)
AXE_TIER = np.array([0, 0, 1, 0, 2, 0, 3, 0, 0], dtype=np.int64)

# Rewards: ObtainDiamond's item values (max 1571 sparse).
REWARD_VALUES = {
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
REWARD = np.zeros(N_ITEMS, dtype=np.float32)
for _name, _value in REWARD_VALUES.items():
    REWARD[ITEM[_name]] = _value
MAX_SCORE = float(REWARD.sum())


# Blocks. The world is a 2D tile map; the agent stands on walkable tiles and faces one neighbour.
# Each block's rules are one named record; the tables the step logic indexes by block id are
# compiled from them below.
@dataclass(frozen=True)
class Block:
    name: str
    walkable: bool = False  # the agent can stand on it
    # open ground a block can be placed on (not water, lava or an existing torch)
    placeable_on: bool = False
    # attack steps to break it per mainhand type ("any": the rest)
    hits: dict[str, int] = field(default_factory=dict)
    drop: str | None = None  # the item breaking it gives
    # what is left once it is broken (a tree: only when its last log is taken)
    leaves: str | None = None


_PICKAXE_HITS = {"wooden_pickaxe": 4, "stone_pickaxe": 3, "iron_pickaxe": 2}  # stone-like blocks
BLOCK_RULES = (
    Block("grass", walkable=True, placeable_on=True),
    Block("sand", walkable=True, placeable_on=True),
    Block("water", walkable=True),
    Block(
        "tree",
        hits={"any": 6, "wooden_axe": 4, "stone_axe": 3, "iron_axe": 2},
        drop="log",
        leaves="grass",
    ),
    Block("stone", hits=_PICKAXE_HITS, drop="cobblestone", leaves="path"),
    Block("coal_ore", hits=_PICKAXE_HITS, drop="coal", leaves="path"),
    Block("iron_ore", hits={"stone_pickaxe": 5, "iron_pickaxe": 3}, drop="iron_ore", leaves="path"),
    Block("diamond_ore", hits={"iron_pickaxe": 5}, drop="diamond", leaves="path"),
    Block("lava", walkable=True),
    Block("path", walkable=True, placeable_on=True),
    Block("crafting_table", hits={"any": 3}, drop="crafting_table", leaves="path"),
    Block("furnace", hits=_PICKAXE_HITS, drop="furnace", leaves="path"),
    Block("dirt", hits={"any": 2}, drop="dirt", leaves="path"),
    Block("cobblestone", hits=_PICKAXE_HITS, drop="cobblestone", leaves="path"),
    Block("torch", walkable=True, hits={"any": 1}, drop="torch", leaves="path"),
    Block("bedrock"),
)
BLOCKS = tuple(b.name for b in BLOCK_RULES)
BLOCK = {name: i for i, name in enumerate(BLOCKS)}
N_BLOCKS = len(BLOCKS)
WALKABLE = np.array([b.walkable for b in BLOCK_RULES])
PLACEABLE_ON = np.array([b.placeable_on for b in BLOCK_RULES])
# Attack steps needed to break a block, per block x mainhand type (0 = cannot be broken with that
# hand).
BREAK_HITS = np.array(
    [[b.hits.get(hand, b.hits.get("any", 0)) for hand in MAINHAND] for b in BLOCK_RULES],
    dtype=np.int64,
)
DROP = np.array([ITEM[b.drop] if b.drop else -1 for b in BLOCK_RULES], dtype=np.int64)
LEAVES = np.array(
    [BLOCK[b.leaves] if b.leaves else i for i, b in enumerate(BLOCK_RULES)], dtype=np.int64
)
# place enum -> (item consumed, block made); row 0 ("none") does nothing.
PLACE_ITEM = np.array([-1] + [ITEM[p] for p in PLACE[1:]], dtype=np.int64)
PLACE_BLOCK = np.array(
    [
        -1,
        BLOCK["dirt"],
        BLOCK["stone"],
        BLOCK["cobblestone"],
        BLOCK["crafting_table"],
        BLOCK["furnace"],
        BLOCK["torch"],
    ],
    dtype=np.int64,
)
# nearbyCraft / nearbySmelt need the table / furnace within this Chebyshev distance
NEARBY_RADIUS = 2


def _recipe(cost: dict[str, int], gain: dict[str, int]) -> np.ndarray:
    """One recipe as a net inventory change row; ``cost`` must be held in full for it to apply."""
    row = np.zeros((2, N_ITEMS), dtype=np.int64)
    for name, n in cost.items():
        row[0, ITEM[name]] = n
    for name, n in gain.items():
        row[1, ITEM[name]] = n
    return row


def _table(recipes: list[list[tuple[dict[str, int], dict[str, int]]]]) -> np.ndarray:
    """(enum value, alternative, cost|gain, item): alternatives are tried in order (e.g. coal before
    planks as fuel); enum value 0 ("none") and padding alternatives have an impossible cost."""
    n_alt = max(len(alts) for alts in recipes)
    table = np.zeros((len(recipes), n_alt, 2, N_ITEMS), dtype=np.int64)
    table[:, :, 0, 0] = MAX_COUNT + 1  # impossible by default
    for value, alts in enumerate(recipes):
        for k, (cost, gain) in enumerate(alts):
            table[value, k] = _recipe(cost, gain)
    return table


_TOOL_MATERIAL = {"wooden": "planks", "stone": "cobblestone", "iron": "iron_ingot"}
CRAFT_RECIPES = _table(
    [
        [],
        [({"stick": 1, "coal": 1}, {"torch": 4})],
        [({"planks": 2}, {"stick": 4})],
        [({"log": 1}, {"planks": 4})],
        [({"planks": 4}, {"crafting_table": 1})],
    ]
)
NEARBY_CRAFT_RECIPES = _table(
    [[]]
    + [
        [({_TOOL_MATERIAL[tool.split("_")[0]]: 3, "stick": 2}, {tool: 1})]
        for tool in NEARBY_CRAFT[1:7]
    ]
    + [[({"cobblestone": 8}, {"furnace": 1})]]
)
NEARBY_SMELT_RECIPES = _table(
    [
        [],
        [
            ({"iron_ore": 1, "coal": 1}, {"iron_ingot": 1}),
            ({"iron_ore": 1, "planks": 1}, {"iron_ingot": 1}),
        ],
        [({"log": 1, "planks": 1}, {"coal": 1}), ({"log": 2}, {"coal": 1})],
    ]
)
