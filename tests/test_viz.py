"""Watching runs: the metrics writer (JSONL always, TensorBoard event files where tensorboard is
installed), episode videos read back frame by frame, and the plots, on tiny runs. The optional
extras (requirements-viz.txt) are skipped cleanly where absent."""

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import codebooks_in

import craft_stone
import craft_wooden
import digstone
import flat_bc
import plots
import random_search
import seihai
import video
from hierarchy.milestones import AGENT_GOALS, MILESTONE_SCORES, MILESTONES, table3
from hierarchy.policy import Hierarchy

# The paper's source, in the shared/ folder in or beside (or above) the checkout, where there is
# one.
PAPER = next(
    (
        d / "shared" / "paper" / "seihai.tex"
        for d in Path(__file__).resolve().parents
        if (d / "shared" / "paper" / "seihai.tex").exists()
    ),
    Path("shared/paper/seihai.tex"),
)


def _event_scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    accumulator_module = pytest.importorskip(
        "tensorboard.backend.event_processing.event_accumulator",
        reason="tensorboard is in requirements-viz.txt",
    )
    accumulator = accumulator_module.EventAccumulator(str(run_dir))
    accumulator.Reload()
    return {
        tag: [(e.step, e.value) for e in accumulator.Scalars(tag)]
        for tag in accumulator.Tags()["scalars"]
    }


def test_metrics_writer_streams_lines_and_reads_back_the_last_run(tmp_path):
    first = seihai.MetricsWriter(tmp_path / "run", {"seed": 1, "lr": 0.1})
    first.add_scalar("losses/td_loss", 2.0, 10)
    first.add_scalar("losses/td_loss", 1.0, 20)
    first.add_scalar("charts/SPS", float("nan"), 20)
    # Not closed yet, as in a run that was killed: what was logged is already on disk.
    curves = seihai.read_metrics(tmp_path / "run")
    assert curves["losses/td_loss"][0].tolist() == [10, 20] and curves["losses/td_loss"][
        1
    ].tolist() == [2.0, 1.0]
    assert math.isnan(curves["charts/SPS"][1][0])
    first.close()
    lines = (tmp_path / "run" / seihai.METRICS_FILE).read_text().splitlines()
    assert json.loads(lines[0])["config"] == {"seed": 1, "lr": 0.1} and len(lines) == 4
    # a rerun into the same directory appends a new run
    second = seihai.MetricsWriter(tmp_path / "run")
    second.add_scalar("losses/td_loss", 5.0, 1)
    second.close()
    assert {tag: v[1].tolist() for tag, v in seihai.read_metrics(tmp_path / "run").items()} == {
        "losses/td_loss": [5.0]
    }
    with open(tmp_path / "run" / seihai.METRICS_FILE, "a") as f:
        f.write('{"tag": "losses/td_loss", "val')  # killed mid-line
    assert seihai.read_metrics(tmp_path / "run")["losses/td_loss"][1].tolist() == [5.0]
    (tmp_path / "run" / seihai.METRICS_FILE).write_text(
        "\n".join(lines + ["oops", lines[1]]) + "\n"
    )
    with pytest.raises(ValueError, match=r"metrics.jsonl:5: not a JSON line"):
        seihai.read_metrics(tmp_path / "run")
    with pytest.raises(FileNotFoundError, match="runs/<run_name>"):
        seihai.read_metrics(tmp_path / "nowhere")


def test_metrics_writer_tensorboard_events(tmp_path):
    writer = seihai.MetricsWriter(tmp_path, {"seed": 1})
    for step in range(3):
        writer.add_scalar("charts/episodic_return", step * 2.0, step * 100)
    writer.close()
    assert _event_scalars(tmp_path) == {
        "charts/episodic_return": [(0, 0.0), (100, 2.0), (200, 4.0)]
    }


def test_training_script_streams_cleanrl_tags(tiny_dataset, tiny_codebooks, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    codebooks_in(tmp_path, tiny_codebooks)
    craft_wooden.train(
        craft_wooden.parse_args(
            [
                "--data-dir",
                str(tiny_dataset),
                "--codebooks",
                "codebooks.npz",
                "--out",
                "cw.pt",
                "--run-name",
                "smoke",
                "--epochs",
                "4",
                "--eval-episodes",
                "2",
                "--eval-max-steps",
                "10",
            ]
        )
    )
    run_dir = tmp_path / "runs" / "smoke"
    curves = seihai.read_metrics(run_dir)
    assert {
        "losses/bc_loss",
        "charts/train_accuracy",
        "charts/validation_accuracy",
        "eval/success_rate",
    } <= set(curves)
    steps, losses = curves["losses/bc_loss"]
    assert len(steps) == 4 and (np.diff(steps) > 0).all() and np.isfinite(losses).all()
    summary = json.loads((run_dir / "craft_wooden.json").read_text())  # the final summary stays
    assert curves["charts/train_accuracy"][1][-1] == pytest.approx(summary["train_accuracy"])
    events = _event_scalars(run_dir)
    assert set(events) == set(curves)
    assert [s for s, _ in events["losses/bc_loss"]] == steps.tolist()
    assert np.allclose([v for _, v in events["losses/bc_loss"]], losses)


def test_every_evaluating_script_films_its_evaluation(
    tiny_dataset, tiny_codebooks, tmp_path, monkeypatch
):
    pytest.importorskip("PIL", reason="Pillow is in requirements-viz.txt")
    monkeypatch.chdir(tmp_path)
    codebooks_in(tmp_path, tiny_codebooks)
    common = [
        "--data-dir",
        str(tiny_dataset),
        "--codebooks",
        "codebooks.npz",
        "--eval-episodes",
        "0",
        "--eval-max-steps",
        "5",
        "--capture-video",
    ]
    tiny_network = ["--channels", "4", "8", "8", "--hidden", "16", "--threads", "1"]
    scripts = {
        "craft_wooden": (craft_wooden, ["--epochs", "1"]),
        "craft_stone": (craft_stone, []),
        "digstone": (digstone, ["--epochs", "1", *tiny_network]),
        "random_search": (random_search, ["--digstone", "digstone.pt"]),
        "flat_bc": (flat_bc, ["--max-epochs", "1", *tiny_network]),
    }  # random_search builds on digstone.pt
    for name, (module, flags) in scripts.items():
        metrics = module.train(
            module.parse_args(common + ["--out", f"{name}.pt", "--run-name", name, *flags])
        )
        # 5 steps and the start
        assert [v["frames"] for v in metrics["videos"]] == [6] * video.EPISODES, name
        assert {Path(v["path"]).resolve().parent for v in metrics["videos"]} == {
            tmp_path / "videos" / name
        }


class RandomActions:
    """A stand-in agent: uniformly random action vectors."""

    def __init__(self):
        self.rng = np.random.default_rng(0)

    def act(self, obs, reset_mask=None, env_ids=None):
        return self.rng.uniform(-1, 1, (len(obs["pov"]), 64)).astype(np.float32)


class TwoPhaseHierarchy(Hierarchy):
    """Hierarchy with a scheduler that hands every env from ChopTree to CraftWoodenPickaxe at
    step 3."""

    def __init__(self):
        class Clock:
            t = 0

            def predict(self, obs):
                Clock.t += 1
                return np.full(len(obs["pov"]), 0 if Clock.t <= 3 else 1)

        super().__init__(Clock(), [RandomActions(), RandomActions()])


def test_compose_frame_shows_the_pov_enlarged_beside_the_panel():
    pytest.importorskip("PIL", reason="Pillow is in requirements-viz.txt")
    pov = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    lines = video.panel_lines(
        7,
        3.0,
        {"inventory": np.eye(18, dtype=np.int64)[9] * 5, "mainhand": 3},
        "SEIHAI",
        "ChopTree",
        20,
    )
    assert [t for t, _ in lines] == [
        "SEIHAI",
        "ChopTree",
        "step 7",
        "return 3",
        "hand: wooden_pickaxe",
        "inventory:",
        "  log 5",
    ]
    frame = video.compose_frame(pov, lines)
    assert frame.shape == (64 * video.POV_SCALE, 64 * video.POV_SCALE + video.PANEL_WIDTH, 3)
    # ffmpeg's macro blocks: no resizing
    assert frame.shape[0] % 16 == 0 and frame.shape[1] % 16 == 0
    assert np.array_equal(
        frame[:, : 64 * video.POV_SCALE], pov.repeat(video.POV_SCALE, 0).repeat(video.POV_SCALE, 1)
    )
    panel = frame[:, 64 * video.POV_SCALE :]
    assert (panel != video.BACKGROUND).any(axis=-1).sum() > 200  # text was drawn


def test_video_has_a_frame_per_step_read_back_with_imageio(tmp_path):
    imageio = pytest.importorskip("imageio.v2", reason="imageio is in requirements-viz.txt")
    pytest.importorskip("imageio_ffmpeg", reason="imageio-ffmpeg is in requirements-viz.txt")
    recorded = video.record_episodes(
        RandomActions(),
        seihai.ENV_ID,
        {"obf_key": 0, "texture_key": 0},
        2,
        7,
        5,
        tmp_path,
        title="test",
        start_inventory={"log": 3},
    )
    assert [Path(r["path"]).name for r in recorded] == ["episode-0.mp4", "episode-1.mp4"]
    # 7 steps (every env frame filmed), the start frame included
    for r in recorded:
        assert r["frames"] == 8 and "strip" not in r
        reader = imageio.get_reader(r["path"])
        assert reader.count_frames() == 8 and reader.get_data(0).shape == (320, 512, 3)
    # no temp files left
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode-0.mp4", "episode-1.mp4"]


def test_hierarchy_video_names_the_agents_and_strips_the_handovers(tmp_path, monkeypatch):
    image_module = pytest.importorskip("PIL.Image", reason="Pillow is in requirements-viz.txt")
    # the fallback where no ffmpeg is installed
    monkeypatch.setattr(video, "video_format", lambda: "gif")
    recorded = video.record_hierarchy_episodes(
        TwoPhaseHierarchy(), seihai.ENV_ID, {"obf_key": 0, "texture_key": 0}, 1, 6, 3, tmp_path
    )
    assert (
        recorded[0]["agents"] == ["ChopTree", "CraftWoodenPickaxe"] and recorded[0]["frames"] == 7
    )
    with image_module.open(recorded[0]["path"]) as gif:
        assert gif.format == "GIF" and gif.n_frames == 7
    # ChopTree's first frame, the hand-over, the end
    with image_module.open(recorded[0]["strip"]) as strip:
        tile = 64 * video.STRIP_SCALE
        assert strip.width == 3 * tile + 2 * 6 and strip.height > tile


def _evaluation(rng: np.random.Generator, reach: list[float], episodes: int) -> dict:
    """An evaluate() result whose episodes reach each agent's goal with the chained probabilities
    ``reach``."""
    goals = [MILESTONES.index((agent, goal)) for agent, goal in AGENT_GOALS.items()]
    draws = rng.random(episodes)
    milestones = np.zeros(episodes, dtype=np.int64)
    for goal, share in zip(goals, reach):
        milestones = np.where(draws < share, goal, milestones)
    scores = MILESTONE_SCORES[milestones]
    return {
        **table3(milestones, scores),
        "scores": scores.tolist(),
        "milestones": milestones.tolist(),
    }


def test_plots_of_a_multi_seed_file_and_learning_curves(tmp_path):
    image_module = pytest.importorskip("PIL.Image", reason="Pillow is in requirements-viz.txt")
    pytest.importorskip("matplotlib", reason="matplotlib is in requirements-viz.txt")
    rng = np.random.default_rng(0)
    reach = {
        "random": [0.2, 0, 0, 0, 0],
        "flat SQIL": [0.5, 0.02, 0, 0, 0],
        "SEIHAI": [0.9, 0.8, 0.7, 0.6, 0.1],
    }
    per_seed = {str(s): {m: _evaluation(rng, r, 20) for m, r in reach.items()} for s in (1, 2, 3)}
    summary = {}
    for method in reach:
        means = [per_seed[s][method]["mean_score"] for s in per_seed]
        summary[method] = {
            "seed_means": means,
            "mean": float(np.mean(means)),
            "ci95": [min(means), max(means)],
            "iqm": float(np.median(means)),
            "iqm_ci95": [min(means), max(means)],
        }
    (tmp_path / "seeds.json").write_text(json.dumps({"summary": summary, "per_seed": per_seed}))
    evaluations, read_summary = plots.load_evaluations(tmp_path / "seeds.json")
    assert read_summary == summary and {m: len(v) for m, v in evaluations.items()} == {
        m: 3 for m in reach
    }

    writer = seihai.MetricsWriter(tmp_path / "runs" / "demo")
    for step in range(0, 500, 10):
        writer.add_scalar("charts/episodic_return", step / 100, step)
    writer.add_scalar("eval/success_rate", 0.5, 500)  # one point: no curve
    writer.close()
    written = plots.main(
        plots.parse_args(
            [str(tmp_path / "runs"), str(tmp_path / "seeds.json"), "--out", str(tmp_path / "png")]
        )
    )
    assert sorted(p.name for p in written) == [
        "curves_demo.png",
        "score_distribution.png",
        "seed_comparison.png",
        "table3_funnel.png",
    ]
    for path in written:
        with image_module.open(path) as png:
            assert png.format == "PNG" and png.width > 400 and png.height > 200
    (tmp_path / "other.json").write_text('{"seihai": {"mean_score": 1}}')
    with pytest.raises(ValueError, match="other.json: not a run_hierarchy.py --json file"):
        plots.main(plots.parse_args([str(tmp_path / "other.json")]))


@pytest.mark.skipif(not PAPER.exists(), reason="no shared/paper/seihai.tex here")
def test_paper_table3_constants_match_the_papers_source():
    tex = PAPER.read_text()
    table = tex[tex.index(r"\label{tab:AgentEvaluation}") :]
    table = table[: table.index(r"\end{tabular}")]
    for agent, (conditional, rate) in plots.PAPER_RATES.items():
        row = re.search(rf"\b{agent}\b.*?\n", table).group(0)
        assert [float(x) / 100 for x in re.findall(r"([\d.]+)\\%", row)] == pytest.approx(
            [conditional, rate]
        )
    ending = {
        int(score): int(n) for score, n in re.findall(r"&\s*(\d+)\s*&\s*(\d+)\s*&", table) if int(n)
    }
    assert ending == plots.PAPER_EPISODES
