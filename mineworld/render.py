"""The pov: an egocentric top-down view, 15x15 tiles of 4x4 pixels around the agent, rotated so the
agent always faces up (what is ahead in the world is above it on screen), in a 64x64x3 uint8 frame.
Seven tiles each way is enough to spot trees and mountains from a distance, as a first-person
Minecraft view does.

Rendering is two gathers: the view's tile ids from the map, then each tile's texture rows from an
atlas laid out so that the gathered rows are already the frame's memory layout.
"""

from __future__ import annotations

import numpy as np

from mineworld.items import BLOCK, N_BLOCKS

VIEW = 15  # tiles across; the agent is in the centre
TILE = 4  # pixels per tile
POV = 64  # frame size; the view fills 60x60 inside a 2-pixel black border
BORDER = (POV - VIEW * TILE) // 2
AGENT = N_BLOCKS  # texture id of the agent sprite

# Base colours (RGB) and a second "detail" colour per texture; patterns make blocks distinct beyond
# hue.
_COLOURS = {
    "grass": ((86, 160, 62), (70, 140, 50)),
    "sand": ((219, 205, 140), (200, 185, 120)),
    "water": ((50, 90, 200), (90, 130, 230)),
    "tree": ((40, 110, 35), (105, 72, 40)),
    "stone": ((125, 125, 125), (100, 100, 100)),
    "coal_ore": ((125, 125, 125), (25, 25, 25)),
    "iron_ore": ((125, 125, 125), (216, 175, 147)),
    "diamond_ore": ((125, 125, 125), (90, 235, 225)),
    "lava": ((230, 90, 20), (250, 200, 40)),
    "path": ((70, 60, 55), (60, 50, 45)),
    "crafting_table": ((150, 100, 55), (90, 60, 30)),
    "furnace": ((80, 80, 80), (240, 140, 40)),
    "dirt": ((134, 96, 67), (110, 78, 52)),
    "cobblestone": ((110, 110, 110), (80, 80, 80)),
    "torch": ((70, 60, 55), (255, 230, 90)),
    "bedrock": ((20, 20, 20), (45, 45, 45)),
    "agent": ((235, 235, 235), (200, 30, 30)),
}
_PATTERNS = {  # which pixels take the detail colour
    "grass": "speckle",
    "sand": "speckle",
    "water": "waves",
    "tree": "trunk",
    "stone": "speckle",
    "coal_ore": "spots",
    "iron_ore": "spots",
    "diamond_ore": "spots",
    "lava": "waves",
    "path": "speckle",
    "crafting_table": "grid",
    "furnace": "centre",
    "dirt": "speckle",
    "cobblestone": "grid",
    "torch": "centre",
    "bedrock": "speckle",
    "agent": "nose",
}


def _pattern(kind: str) -> np.ndarray:
    """Which pixels of a TILE x TILE texture take the detail colour."""
    y, x = np.mgrid[:TILE, :TILE]
    inner = (y >= 1) & (y <= TILE - 2) & (x >= 1) & (x <= TILE - 2)
    masks = {
        "speckle": ((y == 1) & (x == 2)) | ((y == 3) & (x == 0)),
        "waves": (y % 2 == 1) & (x % 3 != 0),
        "trunk": inner,
        "spots": ((y == 1) & (x == 1)) | ((y == 2) & (x == 3)) | ((y == 3) & (x == 0)),
        "grid": (y == 0) | (x == 0),
        "centre": inner,
        "nose": (y == 0) & inner.any(axis=0)[None, :],  # marks the facing: always up
    }
    return masks[kind]


def make_atlas(texture_key: int = 0) -> np.ndarray:
    """Texture rows, shape (N_BLOCKS + 1, TILE, TILE * 3) uint8. ``texture_key`` != 0 remaps the
    palette (the competition's round-2 re-rendered textures): same shapes, new seeded colours."""
    names = list(BLOCK) + ["agent"]
    colours = np.array([_COLOURS[n] for n in names], dtype=np.float64)  # (N, 2, 3)
    if texture_key:
        rng = np.random.default_rng(texture_key)
        base = rng.integers(20, 236, size=(len(names), 3))
        shift = rng.integers(-60, 61, size=(len(names), 3))
        colours = np.stack([base, np.clip(base + shift, 0, 255)], axis=1)
    atlas = np.empty((len(names), TILE, TILE, 3), dtype=np.uint8)
    for i, name in enumerate(names):  # build time only
        mask = _pattern(_PATTERNS[name])
        atlas[i] = np.where(mask[..., None], colours[i, 1], colours[i, 0])
    return atlas.reshape(len(names), TILE, TILE * 3)


def _view_offsets() -> np.ndarray:
    """(4, VIEW, VIEW, 2) map offsets of each screen tile, per facing (north, east, south, west)."""
    r = np.arange(VIEW) - VIEW // 2
    dy, dx = np.meshgrid(r, r, indexing="ij")  # screen row, col offsets when facing north
    # Facing east, "up" on screen is +col in the world: rotate the screen offsets clockwise per
    # quarter turn.
    rotations = [(dy, dx), (dx, -dy), (-dy, -dx), (-dx, dy)]
    return np.stack([np.stack(r_, -1) for r_ in rotations])


VIEW_OFFSETS = _view_offsets()
_PIXEL_ROWS = np.arange(TILE)


def render(tiles: np.ndarray, pos: np.ndarray, facing: np.ndarray, atlas: np.ndarray) -> np.ndarray:
    """Frames (B, 64, 64, 3) uint8 for worlds ``tiles`` (B, H, W), agents at ``pos`` (B, 2) facing
    ``facing``."""
    b = tiles.shape[0]
    cells = pos[:, None, None, :] + VIEW_OFFSETS[facing]  # (B, VIEW, VIEW, 2)
    ids = tiles[np.arange(b)[:, None, None], cells[..., 0], cells[..., 1]].astype(np.int64)
    ids[:, VIEW // 2, VIEW // 2] = AGENT
    # Row index into the atlas for every (tile row, pixel row, tile col): the gather lands in frame
    # layout.
    rows = ids[:, :, None, :] * TILE + _PIXEL_ROWS[None, None, :, None]
    # np.take copies whole rows, faster than the equivalent fancy index atlas[rows].
    view = np.take(atlas.reshape(-1, TILE * 3), rows, axis=0)  # (B, VIEW, TILE, VIEW, TILE*3)
    frame = np.zeros((b, POV, POV, 3), dtype=np.uint8)
    frame[:, BORDER : BORDER + VIEW * TILE, BORDER : BORDER + VIEW * TILE] = view.reshape(
        b, VIEW * TILE, VIEW * TILE, 3
    )
    return frame


def render_map(
    tiles: np.ndarray, pos: tuple[int, int] | None = None, texture_key: int = 0
) -> np.ndarray:
    """A whole map (H, W) as an image (H*7, W*7, 3), for docs/world.md and debugging."""
    atlas = make_atlas(texture_key).reshape(-1, TILE, TILE, 3)
    ids = tiles.astype(np.int64).copy()
    if pos is not None:
        ids[pos] = AGENT
    h, w = ids.shape
    return atlas[ids].transpose(0, 2, 1, 3, 4).reshape(h * TILE, w * TILE, 3)
