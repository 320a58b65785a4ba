"""Pictures of a seeded world (docs/world.md): pov frames and the whole map.

    python -m mineworld.pictures --out docs [--seed 0]

Writes ``pov.png`` (the agent's 64x64 view, upscaled x4, at four spots of one ObtainDiamond world
chosen for their scenery: forest, lake, desert, mountain ores; then the first spot again under
``texture_key=1``) and ``map.png`` (the whole world, the agent's spawn outlined by its view). A
diagnostic: it reads and moves the world's true state. PNGs are written with Pillow
(requirements-viz.txt).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mineworld import cli
from mineworld import items as T
from mineworld.data import atomic_write
from mineworld.envs import MineEnv
from mineworld.render import TILE, VIEW, render_map

SCALE = 4
GAP = 8  # pixels between frames
SCENERY = {
    "forest": ("tree",),
    "lake": ("water",),
    "desert": ("sand",),
    "ores": ("coal_ore", "iron_ore", "diamond_ore"),
}
OUTLINE = np.array([230, 30, 30], dtype=np.uint8)


def write_png(path: Path, image: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 image as a PNG with Pillow, atomically (temp file, then rename)."""
    try:
        from PIL import Image
    except ImportError:
        raise ModuleNotFoundError(
            "writing PNGs needs Pillow: pip install -r requirements-viz.txt"
        ) from None
    atomic_write(
        path, lambda tmp: Image.fromarray(np.asarray(image, dtype=np.uint8)).save(tmp, format="PNG")
    )


def scenic_spot(tiles: np.ndarray, blocks: tuple[str, ...]) -> tuple[int, int]:
    """The standable tile whose view holds the most of ``blocks`` (a box filter by cumulative
    sums)."""
    hits = np.isin(tiles, [T.BLOCK[b] for b in blocks]).astype(np.int64)
    c = np.pad(hits.cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    r = VIEW // 2
    h, w = tiles.shape
    # the border (bedrock) keeps 0: it can never be the best spot
    window = np.zeros((h, w), dtype=np.int64)
    window[r : h - r, r : w - r] = (
        c[VIEW:, VIEW:] - c[:-VIEW, VIEW:] - c[VIEW:, :-VIEW] + c[:-VIEW, :-VIEW]
    )
    standable = np.isin(tiles, [T.BLOCK[b] for b in ("grass", "sand", "path")])
    best = np.argmax(np.where(standable, window, -1))
    return int(best // w), int(best % w)


def _frame_at(env: MineEnv, spot: tuple[int, int]) -> np.ndarray:
    env.core.world.pos[0] = spot
    env.core.world.facing[0] = 0
    return env.core.observe()["pov"][0]


def pov_strip(seed: int) -> np.ndarray:
    """The scenery frames of world ``seed`` and the first again with texture_key=1, side by side,
    x4."""
    env, recoloured = MineEnv(), MineEnv(texture_key=1)
    env.reset(seed=seed)
    recoloured.reset(seed=seed)  # same seed, same world
    spots = [scenic_spot(env.core.world.tiles[0], blocks) for blocks in SCENERY.values()]
    frames = [_frame_at(env, spot) for spot in spots] + [_frame_at(recoloured, spots[0])]
    big = [f.repeat(SCALE, 0).repeat(SCALE, 1) for f in frames]
    gap = np.full((big[0].shape[0], GAP, 3), 255, dtype=np.uint8)
    return np.concatenate([x for f in big for x in (f, gap)][:-1], axis=1)


def world_map(seed: int) -> np.ndarray:
    """World ``seed`` at spawn, the agent drawn in and its view outlined."""
    env = MineEnv()
    env.reset(seed=seed)
    world = env.core.world
    y, x = (int(v) for v in world.pos[0])
    image = render_map(world.tiles[0], (y, x))
    r = VIEW // 2
    top, left, bottom, right = (
        (y - r) * TILE,
        (x - r) * TILE,
        (y + r + 1) * TILE - 1,
        (x + r + 1) * TILE - 1,
    )
    for t in (0, 1):  # a 2-pixel outline
        image[top + t, left : right + 1] = image[bottom - t, left : right + 1] = OUTLINE
        image[top : bottom + 1, left + t] = image[top : bottom + 1, right - t] = OUTLINE
    return image


PROG = "python -m mineworld.pictures"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__.split("\n\n")[0], formatter_class=cli.HelpFormatter
    )
    parser.add_argument(
        "--out", type=cli.output_dir, default="docs", help="output folder (default: %(default)s)"
    )
    parser.add_argument(
        "--seed",
        type=cli.seed,
        default=0,
        help="env seed of the pictured world (default: %(default)s)",
    )
    cli.add_debug_flag(parser)
    cli.run(write_pictures, parser.parse_args(argv), PROG)


def write_pictures(args: argparse.Namespace) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_png(out / "pov.png", pov_strip(args.seed))
    write_png(out / "map.png", world_map(args.seed))
    print(f"wrote {out / 'pov.png'} and {out / 'map.png'}")


if __name__ == "__main__":
    main()
