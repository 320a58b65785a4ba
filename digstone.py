"""DigStone agent (SEIHAI paper, Method: "The DigStone Agent"): Large Margin Imitation (LarMI),
offline.

The DigStone phase of each ObtainDiamond demo (from the wooden pickaxe to the learned stone
threshold of cobblestones, seihai.division_points) is labelled with each step's nearest action of
discretize.py's 60-action codebook, and the ChopTree agent's network shape (three convs, two fully
connected layers with a dueling last layer, on the grey pov; no reconstruction head) learns
"relative values" Q(s, a) with the paper's loss

    J(Q) = max_a [Q(s, a) + T * (a != a_D)] - Q(s, a_D),

which is zero once the demonstrator's action a_D beats every other action by the margin T
(``--margin``). By default the margin of each other action is scaled by its vector's distance from
a_D (``margin_matrix``): K-means splits one behaviour into centroids that differ only in camera
jitter, and a flat margin then leaves their values tied (no single one is the demonstrator's most of
the time), so argmax picks among them and every other action at random. ``--no-margin-by-distance``
gives the paper's flat margin.
The agent samples softmax(Q / ``--temperature``) (0: the paper's argmax, which gets stuck against
walls here) among the actions the demonstrators took in at least ``--min-action-share`` of the
phase's steps: sampling over all 60 now and then picks a crafting action, which spends the planks
the next phase needs.
No environment frames are used for training.

At the end it plays from a reset holding the DigStone start (a wooden pickaxe equipped,
seihai.phase_starts) and reports the conditional success rate: the share of episodes that collect
the learned stone threshold of cobblestones within the budget, counted from ObtainDiamondDense
rewards (+16 per cobblestone), beside the rate of uniformly random codebook actions.

    python digstone.py --data-dir data
        # -> artifacts/digstone.pt, runs/<run_name>/digstone.json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn

import seihai
import video
from mineworld import cli

SCRIPT = "digstone.py"
OBTAIN_DIAMOND_DENSE_ENV = "mineworld/ObtainDiamondDenseVectorObf-v0"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    seihai.add_run_flags(
        parser, "digstone", "artifacts/digstone.pt", seeds="numpy, torch, the split and the envs"
    )
    parser.add_argument("--margin", type=cli.positive_float, default=0.8, help="LarMI margin T")
    parser.add_argument(
        "--margin-by-distance",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="scale the margin by the distance between the two actions' vectors (near-duplicate "
        "centroids are not pushed apart); --no-margin-by-distance is the paper's flat margin",
    )
    parser.add_argument(
        "--temperature",
        type=cli.nonnegative_float,
        default=0.2,
        help="the agent samples softmax(Q / temperature); 0 acts greedily (argmax), as the paper",
    )
    parser.add_argument(
        "--min-action-share",
        type=cli.fraction,
        default=0.001,
        help="act only among codebook actions that are at least this share of the DigStone demo "
        "steps (0: all 60)",
    )
    parser.add_argument(
        "--frame-stack",
        type=cli.positive_int,
        default=1,
        help="grey frames stacked as the network's channels",
    )
    parser.add_argument(
        "--channels",
        type=cli.positive_int,
        nargs=3,
        default=[32, 64, 64],
        help="widths of the three conv layers",
    )
    parser.add_argument(
        "--hidden",
        type=cli.positive_int,
        default=256,
        help="width of the first fully connected layer",
    )
    parser.add_argument(
        "--epochs", type=cli.positive_int, default=8, help="passes over the training set"
    )
    parser.add_argument("--batch-size", type=cli.positive_int, default=64, help="minibatch size")
    parser.add_argument(
        "--learning-rate", type=cli.positive_float, default=2.5e-4, help="Adam learning rate"
    )
    parser.add_argument(
        "--validation-fraction",
        type=cli.fraction,
        default=0.1,
        help="share of demos held out whole for validation accuracy",
    )
    seihai.add_eval_flags(parser, 32, 1000)
    video.add_capture_video_flag(parser)
    seihai.add_compute_flags(parser, threads=True)
    seihai.add_precision_flag(parser)
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    seihai.resolve_precision(args)
    args.run_name = args.run_name or seihai.default_run_name("digstone", args.seed)
    return args


class QNetwork(nn.Module):
    """(B, k, 64, 64) uint8 frames -> relative values over the codebook: ChopTree's three convs and
    two fully connected layers with a dueling last layer. ``precision="bfloat16"`` runs the convs
    and the first linear layer under bfloat16 autocast; the values come out float32 either way."""

    def __init__(
        self,
        frame_stack: int,
        n_actions: int,
        channels: list[int],
        hidden: int,
        precision: str = "float32",
    ):
        super().__init__()
        self.low_precision = seihai.is_bfloat16(precision)
        c1, c2, c3 = channels
        self.encoder = nn.Sequential(
            nn.Conv2d(frame_stack, c1, 8, stride=4),
            nn.ReLU(),  # 64 -> 15
            nn.Conv2d(c1, c2, 4, stride=2),
            nn.ReLU(),  # -> 6
            nn.Conv2d(c2, c3, 3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )  # -> 4
        self.fc = nn.Sequential(nn.Linear(c3 * 4 * 4, hidden), nn.ReLU())
        self.value, self.advantage = nn.Linear(hidden, 1), nn.Linear(hidden, n_actions)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        with torch.autocast(frames.device.type, torch.bfloat16, enabled=self.low_precision):
            hidden = self.fc(self.encoder(frames.float() / 255.0))
        # the dueling head in float32, where the margins between actions' values are resolved
        hidden = hidden.float()
        advantage = self.advantage(hidden)
        return self.value(hidden) + advantage - advantage.mean(dim=1, keepdim=True)


def margin_matrix(codebook: np.ndarray, margin: float, by_distance: bool) -> torch.Tensor:
    """(A, A) margins l(a_D, a): the paper's ``margin * (a != a_D)``, or (``by_distance``) that
    margin scaled by how far apart the two actions' vectors are, capped at 1 at the codebook's
    median distance. K-means splits one behaviour (attack, say) into many centroids that differ only
    in camera jitter; with a flat margin no single one of them is the demonstrator's action most of
    the time in a state, so the margin loss is minimised by leaving their values tied, and the
    argmax is arbitrary. Near-duplicates get a near-zero margin instead."""
    if not by_distance:
        return torch.full((len(codebook),) * 2, margin).fill_diagonal_(0.0)
    distance = np.sqrt(((codebook[:, None, :] - codebook[None, :, :]) ** 2).sum(-1))
    reference = np.median(distance[~np.eye(len(codebook), dtype=bool)])
    return torch.as_tensor(margin * np.minimum(1.0, distance / reference), dtype=torch.float32)


def larmi_loss(q: torch.Tensor, demo_action: torch.Tensor, margins: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of max_a [Q(s, a) + l(a_D, a)] - Q(s, a_D) with l = ``margins[a_D]``
    (zero on the diagonal, so never negative: a = a_D is in the max)."""
    return (
        (q + margins[demo_action]).max(dim=1).values - q.gather(1, demo_action[:, None])[:, 0]
    ).mean()


def dig_stone_demos(
    demos: seihai.Demos, codebooks: seihai.Codebooks, frame_stack: int
) -> dict[str, np.ndarray]:
    """The DigStone phase of every ObtainDiamond demo: ``frames`` (N, k, 64, 64) uint8, ``action``
    (N,) codebook indices and ``trajectory`` (N,) demo indices. The povs of the demos that reach
    the phase are read once each, and only the phase's frames are kept."""
    data = seihai.phased_transitions(demos, codebooks.log_threshold, codebooks.stone_threshold)
    frames, actions, trajectory = [], [], []
    for i, name in enumerate(data.names):
        rows = np.flatnonzero((data.trajectory == i) & (data.phase == seihai.DIG_STONE))
        if rows.size == 0:
            continue
        steps = data.step[rows]
        pov = seihai.grey(demos.pipe.load_trajectory(name).pov)
        frames.append(pov[np.clip(steps[:, None] + np.arange(1 - frame_stack, 1), 0, None)])
        actions.append(
            seihai.nearest_codebook_action(data.action_vector[rows], codebooks.discrete_actions)
        )
        trajectory.append(np.full(rows.size, i))
    if not frames:
        raise ValueError(
            f"no demo under {demos.pipe.data_dir} reaches the DigStone phase; make a larger dataset"
        )
    return {
        "frames": np.concatenate(frames),
        "action": np.concatenate(actions),
        "trajectory": np.concatenate(trajectory),
        "n_trajectories": len(data.names),
    }


class DigStonePolicy:
    """Acts through the codebook on the relative values of the ``allowed`` actions: samples
    softmax(Q / temperature), or argmax_a Q(s, a) at temperature 0 (the paper's greedy policy, which
    in this partially observed world walks into the same wall forever). Stateful when frames are
    stacked: ``act(obs, reset_mask, env_ids)`` takes the rows that start a new episode and which
    envs of the batch the rows are (None: all of them; see seihai.FrameStack).
    ``values(obs, reset_mask, env_ids)`` gives the (B, 60) relative values."""

    def __init__(
        self,
        model: QNetwork,
        codebook: np.ndarray,
        allowed: np.ndarray,
        frame_stack: int,
        device: str,
        temperature: float,
        seed: int,
    ):
        self.model, self.codebook, self.device, self.temperature = (
            model.eval(),
            codebook,
            device,
            temperature,
        )
        self.allowed = allowed
        self.stack = seihai.FrameStack(frame_stack)
        self.rng = np.random.default_rng(seed)

    @torch.inference_mode()
    def values(
        self,
        obs: dict[str, np.ndarray],
        reset_mask: np.ndarray | None = None,
        env_ids: np.ndarray | None = None,
    ) -> np.ndarray:
        frames = torch.as_tensor(
            self.stack.push(obs["pov"], reset_mask, env_ids), device=self.device
        )
        return self.model(frames).cpu().numpy()

    def act(
        self,
        obs: dict[str, np.ndarray],
        reset_mask: np.ndarray | None = None,
        env_ids: np.ndarray | None = None,
        allowed: np.ndarray | None = None,
    ) -> np.ndarray:
        """(B, 64) action vectors; ``allowed`` replaces the agent's own action mask (RandomSearch's
        phase)."""
        q = np.where(
            self.allowed if allowed is None else allowed,
            self.values(obs, reset_mask, env_ids),
            -np.inf,
        )
        if self.temperature == 0:
            return self.codebook[q.argmax(axis=1)]
        logits = (q - q.max(axis=1, keepdims=True)) / self.temperature
        probs = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
        # inverse-CDF sampling
        choice = (probs.cumsum(axis=1) < self.rng.random((len(q), 1))).sum(axis=1)
        return self.codebook[np.minimum(choice, len(self.codebook) - 1)]


def load_policy(
    path: str = "artifacts/digstone.pt", device: str = "cpu", expect: dict[str, Any] | None = None
) -> DigStonePolicy:
    """Load a trained agent; ``expect`` (e.g. ``{"codebook_fingerprint": ...}``) must match what
    made it."""
    payload, meta = seihai.load_artifact(
        path, expect, script=SCRIPT, payload_keys=("model", "codebook", "allowed")
    )
    flags = meta["flags"]
    model = QNetwork(
        flags["frame_stack"],
        len(payload["codebook"]),
        flags["channels"],
        flags["hidden"],
        seihai.recorded_precision(flags),
    ).to(device)
    model.load_state_dict(payload["model"])
    return DigStonePolicy(
        model,
        payload["codebook"],
        payload["allowed"],
        flags["frame_stack"],
        device,
        flags["temperature"],
        meta["seed"],
    )


def evaluate(
    policy: Any,
    env_kwargs: dict[str, Any],
    log_threshold: int,
    stone_threshold: int,
    episodes: int,
    max_steps: int,
    seed: int,
) -> dict[str, Any]:
    """Conditional success rate: from the DigStone start (wooden pickaxe equipped), the share of
    episodes of ObtainDiamondDense whose rewards count ``stone_threshold`` cobblestones (+16 each)
    within ``max_steps``."""
    start_inventory, equipped = seihai.phase_starts(log_threshold, stone_threshold)[
        seihai.DIG_STONE
    ]
    envs = seihai.make_eval_envs(
        env_kwargs, episodes, start_inventory, equipped, max_steps, OBTAIN_DIAMOND_DENSE_ENV
    )
    rates = seihai.goal_success_rates(
        policy, envs, seed, max_steps, {"cobblestone": (seihai.COBBLESTONE, stone_threshold)}
    )
    envs.close()
    return {
        "success_rate": rates["cobblestone"]["success_rate"],
        "mean_cobblestones": rates["cobblestone"]["mean_paid"],
        "mean_steps_to_success": rates["cobblestone"]["mean_steps_to_success"],
        "episodes": episodes,
        "max_steps": max_steps,
        "env_frames": rates["env_steps"],
        "start_inventory": start_inventory,
    }


def train(args: argparse.Namespace) -> dict[str, Any]:
    """LarMI on the DigStone demos, save the agent and evaluate it online; returns the metrics."""
    start = time.time()
    seihai.seed_everything(args.seed)
    torch.set_num_threads(args.threads)
    demos = seihai.load_demos(args.data_dir)
    codebooks = seihai.load_codebooks(
        args.codebooks, expect={"data_fingerprint": demos.fingerprint}
    )
    env_kwargs = dict(demos.env_kwargs)
    dig = dig_stone_demos(demos, codebooks, args.frame_stack)
    is_val = seihai.split_trajectories(dig["n_trajectories"], args.validation_fraction, args.seed)[
        dig["trajectory"]
    ]
    train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    allowed = seihai.action_support(
        dig["action"][train_idx], len(codebooks.discrete_actions), args.min_action_share
    )
    print(
        f"{len(dig['action'])} DigStone demo steps ({len(train_idx)} train / {len(val_idx)} "
        f"validation), acting among {allowed.sum()} of {len(codebooks.discrete_actions)} actions, "
        f"stone threshold {codebooks.stone_threshold}"
    )

    device = torch.device(args.device)
    model = QNetwork(
        args.frame_stack,
        len(codebooks.discrete_actions),
        args.channels,
        args.hidden,
        args.precision,
    ).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=args.learning_rate)
    margins = margin_matrix(codebooks.discrete_actions, args.margin, args.margin_by_distance).to(
        device
    )
    frames, actions = torch.as_tensor(dig["frames"]), torch.as_tensor(dig["action"])
    rng = np.random.default_rng(args.seed)
    writer = seihai.MetricsWriter(Path("runs") / args.run_name, vars(args))

    @torch.no_grad()
    def score(index: np.ndarray) -> tuple[float, float]:
        """(LarMI loss, argmax accuracy) over ``index``."""
        if len(index) == 0:
            return float("nan"), float("nan")
        loss, hits = 0.0, 0
        for chunk in np.array_split(index, max(1, len(index) // 1024)):
            q = model(frames[chunk].to(device))
            loss += larmi_loss(q, actions[chunk].to(device), margins).item() * len(chunk)
            hits += int((q.argmax(1).cpu() == actions[chunk]).sum())
        return loss / len(index), hits / len(index)

    history, updates = [], 0
    for epoch in cli.progress_range(args.epochs, "digstone training"):
        model.train()
        # train metrics are the epoch's own minibatches' (a second pass would cost a third of it)
        loss_sum, hits = 0.0, 0
        for batch in np.array_split(
            rng.permutation(train_idx), max(1, len(train_idx) // args.batch_size)
        ):
            q = model(frames[batch].to(device))
            loss = larmi_loss(q, actions[batch].to(device), margins)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            updates += 1
            loss_sum += loss.item() * len(batch)
            hits += int((q.detach().argmax(1).cpu() == actions[batch]).sum())
        model.eval()
        train_loss, train_acc = loss_sum / len(train_idx), hits / len(train_idx)
        val_loss, val_acc = score(val_idx)
        history.append(
            {
                "epoch": epoch,
                "train_loss": train_loss,
                "train_accuracy": train_acc,
                "validation_loss": val_loss,
                "validation_accuracy": val_acc,
            }
        )
        print(
            f"epoch {epoch:3d} larmi train {train_loss:.4f} val {val_loss:.4f}, acc train "
            f"{train_acc:.3f} val {val_acc:.3f}"
        )
        for tag, value in (
            ("losses/larmi_loss", train_loss),
            ("losses/validation_larmi_loss", val_loss),
            ("charts/train_accuracy", train_acc),
            ("charts/validation_accuracy", val_acc),
        ):
            # global_step: gradient updates (no env frames offline)
            writer.add_scalar(tag, value, updates)
    meta = seihai.provenance(SCRIPT, args, codebooks, env_kwargs=env_kwargs, env_frames=0)
    seihai.save_artifact(
        args.out,
        {"model": model.state_dict(), "codebook": codebooks.discrete_actions, "allowed": allowed},
        meta,
    )
    metrics: dict[str, Any] = {
        "env_frames": 0,
        "history": history,
        "n_train": len(train_idx),
        "n_validation": len(val_idx),
        "train_seconds": time.time() - start,
    }

    if args.eval_episodes > 0:
        policy = load_policy(
            args.out, args.device, expect={"codebook_fingerprint": codebooks.fingerprint}
        )
        baseline = seihai.RandomCodebookPolicy(codebooks.discrete_actions, args.seed)
        metrics["eval"] = {
            label: evaluate(
                acting,
                env_kwargs,
                codebooks.log_threshold,
                codebooks.stone_threshold,
                args.eval_episodes,
                args.eval_max_steps,
                args.eval_seed,
            )
            for label, acting in (("digstone", policy), ("random_codebook", baseline))
        }
        metrics["eval_env_frames"] = sum(r["env_frames"] for r in metrics["eval"].values())
        for label, result in metrics["eval"].items():
            print(
                f"online {label}: {codebooks.stone_threshold} cobblestones from "
                f"{result['start_inventory']} within {args.eval_max_steps} steps in "
                f"{result['success_rate']:.1%} of {args.eval_episodes} episodes (mean "
                f"{result['mean_cobblestones']:.1f} cobblestones)"
            )
            writer.add_scalar(f"eval/{label}/success_rate", result["success_rate"], updates)
            writer.add_scalar(
                f"eval/{label}/mean_cobblestones", result["mean_cobblestones"], updates
            )
    if args.capture_video:
        phase_start = seihai.phase_starts(codebooks.log_threshold, codebooks.stone_threshold)
        metrics["videos"] = video.film_evaluation(
            load_policy(args.out, args.device),
            OBTAIN_DIAMOND_DENSE_ENV,
            env_kwargs,
            args,
            "DigStone",
            start=phase_start[seihai.DIG_STONE],
        )
    metrics["wall_seconds"] = time.time() - start
    seihai.write_json(Path("runs") / args.run_name / "digstone.json", metrics)
    writer.close()
    print(
        f"env_frames=0 (eval {metrics.get('eval_env_frames', 0)}) -> {args.out} "
        f"({metrics['wall_seconds']:.1f}s)"
    )
    return metrics


if __name__ == "__main__":
    cli.run(train, parse_args())
