"""Procedural world generation: one 2D tile map per seed, vectorized over tiles (Crafter's worldgen,
in numpy).

Layers of smooth value noise decide the biome of every tile at once: lakes where the elevation is
low, stone mountains where it is high (with caves, ores by depth and lava deep inside), desert where
it is dry, grassland with tree clusters elsewhere. Depth is the distance into a mountain, so iron
sits deeper than coal and diamonds deepest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mineworld.items import BLOCK

PAD = 8  # bedrock border; >= the pov's view radius so rendering never indexes outside the map


@dataclass(frozen=True)
class WorldParams:
    """Knobs of one task's world; part of the world's calibrated contract (see
    mineworld.calibrate)."""

    size: int = 64
    tree_density: float = 0.30  # probability of a tree on a tile inside a forest patch
    forest_fraction: float = 0.22  # share of grassland that is forest
    mountain_fraction: float = 0.30
    lake_fraction: float = 0.10
    desert_fraction: float = 0.12
    coal_rate: float = 0.05
    iron_rate: float = 0.025
    diamond_rate: float = 0.006
    lava_rate: float = 0.10  # share of deep mountain tiles that are lava
    logs_per_tree: tuple[int, int] = (3, 6)  # uniform in [low, high)


def _noise(rng: np.random.Generator, size: int, cell: int) -> np.ndarray:
    """Smooth value noise in [0, 1): a random coarse grid, bilinearly upsampled."""
    n = size // cell + 2
    grid = rng.random((n, n))
    coords = np.arange(size) / cell
    i = coords.astype(np.int64)
    f = coords - i
    f = f * f * (3 - 2 * f)  # smoothstep, avoids grid-aligned creases
    rows = grid[i] * (1 - f)[:, None] + grid[i + 1] * f[:, None]
    return rows[:, i] * (1 - f)[None, :] + rows[:, i + 1] * f[None, :]


def _fbm(rng: np.random.Generator, size: int) -> np.ndarray:
    """Two octaves of value noise, rescaled to ranks in [0, 1) so fractions map to exact tile
    shares."""
    field = 0.7 * _noise(rng, size, 16) + 0.3 * _noise(rng, size, 6)
    return field.argsort(axis=None).argsort().reshape(size, size) / field.size


def _depth(mask: np.ndarray, max_depth: int = 12) -> np.ndarray:
    """Chebyshev distance of each True tile to the nearest False tile (capped), by repeated
    erosion."""
    depth = np.zeros(mask.shape, dtype=np.int64)
    inside = mask.copy()
    for d in range(1, max_depth + 1):
        depth[inside] = d
        padded = np.pad(inside, 1, constant_values=False)
        eroded = np.ones_like(inside)
        for dy in (0, 1, 2):
            for dx in (0, 1, 2):
                eroded &= padded[dy : dy + mask.shape[0], dx : dx + mask.shape[1]]
        inside = eroded
        if not inside.any():
            break
    return depth


def generate(seed: int, params: WorldParams) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Make one world.

    Returns ``tiles`` (size+2*PAD, size+2*PAD) uint8 block ids with a bedrock border, ``tree_logs``
    (same shape) logs left in each tree, and the spawn tile ``(row, col)`` in padded coordinates.
    """
    rng = np.random.default_rng(seed)
    size = params.size
    elevation, moisture, forest, caves, ore = (_fbm(rng, size) for _ in range(5))
    # A guaranteed mountain: lift elevation around a random centre so every world has stone, ores
    # and a diamond.
    cy, cx = rng.integers(size // 4, 3 * size // 4, size=2)
    yy, xx = np.mgrid[:size, :size]
    bump = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * (size / 6) ** 2))
    elevation = (elevation + 0.8 * bump).argsort(axis=None).argsort().reshape(
        size, size
    ) / elevation.size

    tiles = np.full((size, size), BLOCK["grass"], dtype=np.uint8)
    mountain = elevation >= 1 - params.mountain_fraction
    lake = elevation < params.lake_fraction
    desert = (
        ~mountain & ~lake & (moisture < params.desert_fraction / (1 - params.mountain_fraction))
    )
    tiles[desert] = BLOCK["sand"]
    tiles[lake] = BLOCK["water"]
    # mountains turn to stone below; no trees buried there
    grass = (tiles == BLOCK["grass"]) & ~mountain
    trees = (
        grass
        & (forest >= 1 - params.forest_fraction)
        & (rng.random((size, size)) < params.tree_density)
    )
    tiles[trees] = BLOCK["tree"]

    depth = _depth(mountain)
    tiles[mountain] = BLOCK["stone"]
    # Tunnels: a thin band of the cave noise, open only inside the mountain's outer half.
    tunnel = mountain & (np.abs(caves - 0.5) < 0.025) & (depth <= 4)
    tiles[tunnel] = BLOCK["path"]
    stone = tiles == BLOCK["stone"]
    roll = rng.random((size, size))
    tiles[stone & (depth >= 1) & (roll < params.coal_rate)] = BLOCK["coal_ore"]
    tiles[stone & (depth >= 3) & (roll >= 1 - params.iron_rate)] = BLOCK["iron_ore"]
    deep = stone & (depth >= 5)
    diamonds = deep & (ore < params.diamond_rate * 4) & (roll > 0.75)
    # at least one diamond per world: at the deep stone tile of the lowest ore noise, the
    if not diamonds.any():
        # likeliest diamond spot, far from the lava (the highest ore noise), which walls some in
        pool = deep if deep.any() else stone & (depth == depth[stone].max())
        diamonds.flat[np.flatnonzero(pool)[ore[pool].argmin()]] = True
    tiles[diamonds] = BLOCK["diamond_ore"]
    lava = deep & ~diamonds & (ore >= 1 - params.lava_rate)
    tiles[lava] = BLOCK["lava"]

    tree_logs = np.zeros((size, size), dtype=np.uint8)
    tree_logs[trees] = rng.integers(*params.logs_per_tree, size=int(trees.sum()))

    spawnable = np.flatnonzero(np.isin(tiles, [BLOCK["grass"], BLOCK["sand"], BLOCK["water"]]))
    spawn = int(rng.choice(spawnable))
    tiles = np.pad(tiles, PAD, constant_values=BLOCK["bedrock"])
    tree_logs = np.pad(tree_logs, PAD)
    return tiles, tree_logs, (spawn // size + PAD, spawn % size + PAD)
