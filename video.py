"""Episode videos: watch an agent play (a named diagnostic, for people only).

Each frame shows the pov enlarged and beside it the episode's step, its return so far, the item in
hand and the inventory, read from the world's raw state (the mineworld env kwarg
``info_state=True``: shown to the viewer, never given to an agent, which acts on the observation
alone) and, for the hierarchy, the name of the agent the scheduler chose for that step, so a viewer
sees the hand-overs. On real MineRL ids the panel has no inventory (their env exposes none). Videos
are MP4 (imageio with its ffmpeg plugin) or, where no ffmpeg is installed, GIF (Pillow, every k-th
frame of long episodes); both are in requirements-viz.txt. A hierarchy episode also gets a strip of
the frames where each agent first took over, and the last.

    python run_hierarchy.py --quick --capture-video
        # -> videos/artifacts_quick/hierarchy/episode-<i>.mp4
    python choptree.py --capture-video
        # likewise every script that evaluates, --capture-video
    python film_hierarchy.py --artifacts artifacts --start log=5 --out videos/from_logs
        # the hierarchy from a phase's start (film_hierarchy.py: this module has no command)
"""

from __future__ import annotations

import argparse
import functools
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import mineworld
import seihai
from mineworld import items
from mineworld.data import TEMP_WRITE_PREFIX
from mineworld.pictures import write_png

EPISODES = 3  # episodes each --capture-video films
FPS = 20  # MineRL's frame rate
POV_SCALE = 5  # the 64x64 pov at 320x320
PANEL_WIDTH = 192  # text beside it: frames of 512x320, both multiples of ffmpeg's 16-pixel blocks
STRIP_SCALE = 3  # strip tiles: the pov at 192x192 with the text below
STRIP_TEXT_LINES = 6
FONT_SIZE = 13
LINE_HEIGHT = 16
PANEL_LINES = (POV_SCALE * 64 - 8) // LINE_HEIGHT
GIF_MAX_FRAMES = 400  # a GIF keeps every k-th frame so that one episode is at most this many
BACKGROUND = (24, 24, 28)
TEXT = (235, 235, 235)
DIM = (150, 150, 160)
AGENT_COLOURS = dict(
    zip(
        seihai.PHASES,
        [
            (120, 200, 90),
            (230, 180, 80),
            (150, 160, 255),
            (240, 120, 120),
            (210, 130, 230),
            (230, 230, 120),
            (110, 220, 230),
        ],
    )
)


@functools.lru_cache(maxsize=1)
def _font() -> Any:
    from PIL import ImageFont

    return ImageFont.load_default(size=FONT_SIZE)


def _pil() -> Any:
    try:
        from PIL import Image, ImageDraw
    except ImportError:
        raise ModuleNotFoundError(
            "videos and their frames need Pillow: pip install -r requirements-viz.txt"
        ) from None
    return Image, ImageDraw


def compose_frame(
    pov: np.ndarray,
    lines: Sequence[tuple[str, tuple[int, int, int]]],
    scale: int = POV_SCALE,
    panel: int = PANEL_WIDTH,
    below: bool = False,
) -> np.ndarray:
    """(H, W, 3) uint8: the (64, 64, 3) ``pov`` enlarged ``scale`` times with ``lines`` of (text,
    colour) on a panel ``panel`` pixels wide beside it (or, ``below``, as tall under it)."""
    Image, ImageDraw = _pil()
    big = np.asarray(pov, dtype=np.uint8).repeat(scale, 0).repeat(scale, 1)
    h, w, _ = big.shape
    canvas = Image.new("RGB", (w, h + panel) if below else (w + panel, h), BACKGROUND)
    canvas.paste(Image.fromarray(big), (0, 0))
    draw = ImageDraw.Draw(canvas)
    x, y = (6, h + 4) if below else (w + 10, 8)
    for text, colour in lines:
        draw.text((x, y), text, fill=colour, font=_font())
        y += LINE_HEIGHT
    return np.asarray(canvas)


def panel_lines(
    step: int,
    episode_return: float,
    state: dict[str, np.ndarray] | None,
    title: str,
    agent: str | None,
    max_lines: int,
) -> list[tuple[str, tuple[int, int, int]]]:
    """The panel's text: title, active agent, step, return, item in hand and the non-zero inventory
    (from the world's raw ``state`` row, if any), cut to ``max_lines``."""
    lines = [(title, DIM)] if title else []
    if agent is not None:
        lines.append((agent, AGENT_COLOURS.get(agent, TEXT)))
    lines += [(f"step {step}", TEXT), (f"return {episode_return:g}", TEXT)]
    if state is not None:
        lines += [(f"hand: {items.MAINHAND[int(state['mainhand'])]}", TEXT), ("inventory:", DIM)]
        lines += [(f"  {name} {n}", TEXT) for name, n in inventory(state)] or [("  empty", DIM)]
    return lines[:max_lines]


def inventory(state: dict[str, np.ndarray]) -> list[tuple[str, int]]:
    """(item, count) of the items held, in MineRL's order."""
    return [(name, int(n)) for name, n in zip(items.INVENTORY_ITEMS, state["inventory"]) if n > 0]


def video_format() -> str:
    """ "mp4" where imageio and its ffmpeg binary are installed, else "gif" where Pillow is."""
    try:
        import imageio.v2  # noqa: F401 - the writer
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
        return "mp4"
    except (ImportError, RuntimeError):
        _pil()
        return "gif"


class EpisodeWriter:
    """Frames appended one at a time to ``<stem>.mp4`` (streamed to ffmpeg) or ``<stem>.gif`` (every
    k-th of at most ``max_frames``, kept to at most GIF_MAX_FRAMES), written under a hidden temp
    name and renamed into place by ``close()``, which returns the path."""

    def __init__(self, stem: Path, fps: int, max_frames: int, fmt: str | None = None):
        self.format = fmt or video_format()
        self.path = stem.with_name(f"{stem.name}.{self.format}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f"{TEMP_WRITE_PREFIX}{self.path.name}")
        self.fps, self.frames = fps, 0
        self.stride = max(1, math.ceil(max_frames / GIF_MAX_FRAMES))
        if self.format == "mp4":
            import imageio.v2 as imageio

            self.writer = imageio.get_writer(
                self.tmp,
                format="FFMPEG",
                fps=fps,
                codec="libx264",
                quality=7,
                ffmpeg_log_level="error",
            )
        else:
            self.kept: list[np.ndarray] = []

    def append(self, frame: np.ndarray) -> None:
        if self.format == "mp4":
            self.writer.append_data(frame)
        elif self.frames % self.stride == 0:
            self.kept.append(frame)
        self.frames += 1

    def close(self) -> Path:
        try:
            if self.format == "mp4":
                self.writer.close()
            else:
                Image, _ = _pil()
                first, *rest = [Image.fromarray(f) for f in self.kept]
                first.save(
                    self.tmp,
                    format="GIF",
                    save_all=True,
                    append_images=rest,
                    loop=0,
                    duration=round(1000 * self.stride / self.fps),
                )
            os.replace(self.tmp, self.path)
        except BaseException:
            self.tmp.unlink(missing_ok=True)
            raise
        return self.path


def add_capture_video_flag(parser: argparse.ArgumentParser, per_env: bool = False) -> None:
    """``--capture-video``: a component script also films ``EPISODES`` of its evaluation episodes
    (``per_env``: of each env it evaluates in)."""
    parser.add_argument(
        "--capture-video",
        action="store_true",
        help=f"also film {EPISODES} evaluation episodes{' per env' if per_env else ''} into "
        "videos/<run_name>/ (needs requirements-viz.txt)",
    )


def film_evaluation(
    policy: Any,
    env_id: str,
    env_kwargs: dict[str, Any],
    args: argparse.Namespace,
    title: str,
    subdir: str = "",
    start: tuple[dict[str, int] | None, str | None] = (None, None),
) -> list[dict[str, Any]]:
    """What ``--capture-video`` films: ``record_episodes`` of ``EPISODES`` of a script's evaluation
    worlds (``args.eval_seed``, ``args.eval_max_steps``) into videos/<run_name>/<subdir>, from
    ``start`` (inventory, equipped item)."""
    return record_episodes(
        policy,
        env_id,
        env_kwargs,
        EPISODES,
        args.eval_max_steps,
        args.eval_seed,
        Path("videos") / args.run_name / subdir,
        title=title,
        start_inventory=start[0],
        start_equipped=start[1],
    )


def _make_envs(
    env_id: str,
    episodes: int,
    env_kwargs: dict[str, Any],
    max_steps: int,
    start_inventory: dict[str, int] | None,
    start_equipped: str | None,
) -> Any:
    """The evaluation's env, with the raw state in info (mineworld ids; a MineRL env has none to
    give)."""
    if mineworld.minerl_compat.is_minerl_id(env_id):
        return mineworld.make_data_vec_env(
            env_id, episodes, env_kwargs, max_episode_steps=max_steps
        )
    return mineworld.make_vec_env(
        env_id,
        episodes,
        obf_key=env_kwargs["obf_key"],
        texture_key=env_kwargs["texture_key"],
        max_episode_steps=max_steps,
        start_inventory=start_inventory,
        start_equipped=start_equipped,
        info_state=True,
    )


def _state_row(info: dict[str, Any], i: int) -> dict[str, np.ndarray] | None:
    return {key: info[key][i] for key in ("inventory", "mainhand")} if "inventory" in info else None


def record_episodes(
    policy: Any,
    env_id: str,
    env_kwargs: dict[str, Any],
    episodes: int,
    max_steps: int,
    seed: int,
    out_dir: str | Path,
    title: str = "",
    start_inventory: dict[str, int] | None = None,
    start_equipped: str | None = None,
    active_agent: Callable[[], Sequence[str]] | None = None,
) -> list[dict[str, Any]]:
    """Play and film the first episode of each of ``episodes`` envs of ``env_id`` (env i plays the
    world of ``seed + i``, at most ``max_steps`` steps, from ``start_inventory``/``start_equipped``
    if given) into ``out_dir/episode-<i>.mp4``, through seihai's one rollout
    (``seihai.play_first_episodes``); every env frame is filmed. ``active_agent()``, called after
    each step, names the agent that acted on each env's frame: frames show it, and
    ``episode-<i>-handovers.png`` shows the frame where each agent first took over, and the last.
    Returns per episode its path, frame count, return and the agents in the order they took
    over."""
    out_dir = Path(out_dir)
    envs = _make_envs(env_id, episodes, env_kwargs, max_steps, start_inventory, start_equipped)
    fmt = video_format()
    writers = [
        EpisodeWriter(out_dir / f"episode-{i}", FPS, max_steps + 1, fmt) for i in range(episodes)
    ]
    returns, steps = np.zeros(episodes), np.zeros(episodes, dtype=np.int64)
    takeovers: list[dict[str, tuple[np.ndarray, int, float, dict | None]]] = [
        {} for _ in range(episodes)
    ]
    last: list[tuple[np.ndarray, int, float, dict | None] | None] = [None] * episodes

    def film(i: int, pov: np.ndarray, state: dict | None, agent: str | None) -> None:
        writers[i].append(
            compose_frame(
                pov, panel_lines(int(steps[i]), returns[i], state, title, agent, PANEL_LINES)
            )
        )
        if agent is not None:
            snapshot = (pov.copy(), int(steps[i]), float(returns[i]), state)
            takeovers[i].setdefault(agent, snapshot)
            last[i] = snapshot

    for step in seihai.play_first_episodes(policy, envs, seed, max_steps):
        agents = list(active_agent()) if active_agent is not None else [None] * episodes
        for i in np.flatnonzero(step.live):
            film(i, step.obs["pov"][i], _state_row(step.info, i), agents[i])
        returns += np.where(step.live, step.reward, 0.0)
        steps += step.live
        # same-step autoreset: the episode's last frame is in final_obs
        for i in np.flatnonzero(step.live & step.ended):
            film(
                i,
                step.step_info["final_obs"][i]["pov"],
                _state_row(step.step_info.get("final_info", {}), i),
                agents[i],
            )
    envs.close()
    recorded = []
    for i, writer in enumerate(writers):
        path = writer.close()
        entry = {
            "path": str(path),
            "frames": writer.frames,
            "return": float(returns[i]),
            "agents": list(takeovers[i]),
        }
        if takeovers[i]:
            entry["strip"] = str(
                write_strip(
                    out_dir / f"episode-{i}-handovers.png",
                    [*takeovers[i].items(), ("end", last[i])],
                )
            )
        recorded.append(entry)
    frames = ", ".join(str(entry["frames"]) for entry in recorded)
    scores = ", ".join(f"{entry['return']:g}" for entry in recorded)
    print(f"filmed {episodes} episodes ({frames} frames, returns {scores}) -> {out_dir}/")
    return recorded


def write_strip(
    path: Path, moments: list[tuple[str, tuple[np.ndarray, int, float, dict | None]]]
) -> Path:
    """A PNG of one tile per (agent, (pov, step, return, state)) moment side by side, each the pov
    with its agent, step, return and inventory written below."""
    tiles = []
    for agent, (pov, step, episode_return, state) in moments:
        lines = [
            (agent, AGENT_COLOURS.get(agent, TEXT)) if agent != "end" else ("episode over", DIM),
            (f"step {step}, return {episode_return:g}", TEXT),
        ]
        if state is not None:
            held = ", ".join(f"{name} {n}" for name, n in inventory(state)) or "inventory empty"
            lines += [(f"hand: {items.MAINHAND[int(state['mainhand'])]}", TEXT), *_wrap(held, 26)]
        lines = (lines + [("", TEXT)] * STRIP_TEXT_LINES)[:STRIP_TEXT_LINES]
        tiles.append(
            compose_frame(
                pov, lines, scale=STRIP_SCALE, panel=STRIP_TEXT_LINES * LINE_HEIGHT + 8, below=True
            )
        )
    gap = np.full((tiles[0].shape[0], 6, 3), 255, dtype=np.uint8)
    write_png(path, np.concatenate([x for tile in tiles for x in (tile, gap)][:-1], axis=1))
    return path


def _wrap(text: str, width: int) -> list[tuple[str, tuple[int, int, int]]]:
    """``text`` broken at ", " into lines of at most ``width`` characters."""
    lines, current = [], ""
    for part in filter(None, text.split(", ")):
        candidate = f"{current}, {part}" if current else part
        if len(candidate) > width and current:
            lines.append(current)
            candidate = part
        current = candidate
    return [(line, TEXT) for line in lines + ([current] if current else [])]


def record_hierarchy_episodes(
    hierarchy: Any,
    env_id: str,
    env_kwargs: dict[str, Any],
    episodes: int,
    max_steps: int,
    seed: int,
    out_dir: str | Path,
    start_inventory: dict[str, int] | None = None,
    start_equipped: str | None = None,
) -> list[dict[str, Any]]:
    """``record_episodes`` of SEIHAI's hierarchy, each frame naming the agent its scheduler chose
    (read from ``hierarchy.memory["phase"]``, each env's phase index after every ``act``). It
    plays its own episodes, so pass a hierarchy whose agents start fresh (new batch size, new
    episodes)."""
    return record_episodes(
        hierarchy,
        env_id,
        env_kwargs,
        episodes,
        max_steps,
        seed,
        out_dir,
        title="SEIHAI",
        start_inventory=start_inventory,
        start_equipped=start_equipped,
        active_agent=lambda: [seihai.PHASES[p] for p in hierarchy.memory["phase"]],
    )
