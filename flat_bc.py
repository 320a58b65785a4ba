"""Flat behaviour cloning baselines (no hierarchy): one policy for all of ObtainDiamond, cloned from
every demo step.

The baselines SEIHAI is measured against in ``run_hierarchy.py --compare`` (for an honest
headline). A careful flat baseline must be able to play the whole task, so it acts over every
phase's actions in one set (the 60 move/mine centroids of discretize.py plus both crafting phases'
Dirichlet-process actions: ``--action-set flat``; ``--action-set iron`` adds the smelting and
iron-crafting actions of craft_iron.py's checkpoint, the baseline of the hierarchies that reach
iron) and sees what SEIHAI's agents see together: the
grey pov (``--frame-stack`` frames) and the 64-d observation vector (where the inventory lives), and
the set action it took at the previous step (``--prev-action``: the demos hold attack for the
consecutive steps a block needs and pause for runs of steps, so a policy of the frame alone puts the
same probability on attack at every step facing a tree and rarely lands the 6 hits in a row; with
its last action it can go on doing what it was doing). The network is the pixel agents' (three conv
layers, two fully connected layers) with a small MLP branch for the vector and an embedding of the
previous action joined before the fully connected layers; ``--memory gru`` adds a recurrent core, as
the strongest 2020 BC entries had memory: a GRU trained by truncated backpropagation through time
over ``--seq-len`` windows of whole demos laid end to end on parallel streams, its state carried
from window to window and zeroed where a demo starts, so that in training as at evaluation the state
runs through a whole episode.

Training is cross-entropy on the nearest set action of each demo step, on the demos that are not
held out; the epoch count is chosen by the held-out demos' loss (early stopping: the best epoch's
weights are kept, training stops after ``--patience`` epochs without improvement). The policy
samples softmax(logits / ``--temperature``). No env frames are used in training.

A handicapped baseline (pov only, the 60 move/mine actions, one epoch) is
``--action-set codebook --no-obs-vector --no-prev-action --frame-stack 1
--max-epochs 1``: it cannot craft a wooden pickaxe, so it cannot pass 11 points.

    python flat_bc.py --data-dir data
        # -> artifacts/flat_bc.pt, runs/<run_name>/flat_bc.json
    python flat_bc.py --data-dir data --memory gru --out artifacts/flat_bc_gru.pt
    python flat_bc.py --data-dir data --action-set iron --out artifacts/flat_bc_iron.pt
        # past the paper: the flat set and craft_iron.py's actions (needs artifacts/craft_iron.pt)
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

import mineworld.data
import seihai
import video
from mineworld import cli

SCRIPT = "flat_bc.py"
ENV_ID = "mineworld/ObtainDiamondVectorObf-v0"  # sparse rewards: the score is the competition's


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    seihai.add_run_flags(
        parser, "flat_bc", "artifacts/flat_bc.pt", seeds="numpy, torch, the split and the sampling"
    )
    parser.add_argument(
        "--action-set",
        choices=("flat", "iron", "codebook"),
        default="flat",
        help="flat: every phase's actions, crafting included; iron: those and the smelting and "
        "iron-crafting actions of the --craft-iron checkpoint, so that it can make an iron "
        "pickaxe; codebook: the 60 move/mine actions only (a handicapped baseline, which cannot "
        "craft a pickaxe)",
    )
    parser.add_argument(
        "--craft-iron",
        type=str,
        default="artifacts/craft_iron.pt",
        help="with --action-set iron: the craft_iron.py checkpoint whose action set (the "
        "CraftIronPickaxe phase's clustered actions) joins the flat set",
    )
    parser.add_argument(
        "--obs-vector",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also feed the observation vector (--no-obs-vector: the pov only)",
    )
    parser.add_argument(
        "--memory",
        choices=("none", "gru"),
        default="none",
        help="none: a feed-forward policy; gru: a recurrent core carried through the episode",
    )
    parser.add_argument(
        "--prev-action",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also feed the previous step's set action (an embedding; a start token at the first "
        "step): the demos hold attack for runs of steps, which a policy of the frame alone "
        "cannot repeat",
    )
    parser.add_argument(
        "--prev-action-dim",
        type=cli.positive_int,
        default=32,
        help="--prev-action: width of the previous action's embedding",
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
        help="width of the fully connected layer (and the GRU)",
    )
    parser.add_argument(
        "--vector-hidden",
        type=cli.positive_int,
        default=64,
        help="width of the observation vector's branch",
    )
    parser.add_argument(
        "--seq-len",
        type=cli.positive_int,
        default=32,
        help="--memory gru: steps of each window backpropagated through (the state is carried on)",
    )
    parser.add_argument(
        "--streams",
        type=cli.positive_int,
        default=16,
        help="--memory gru: demos played in parallel; a minibatch is one window of each",
    )
    parser.add_argument(
        "--max-epochs",
        type=cli.positive_int,
        default=10,
        help="most passes over the training demos (early stopping usually ends sooner)",
    )
    parser.add_argument(
        "--patience",
        type=cli.nonnegative_int,
        default=2,
        help="stop after this many epochs without a lower validation loss (the best is kept)",
    )
    parser.add_argument(
        "--batch-size",
        type=cli.positive_int,
        default=128,
        help="demo steps per minibatch (feed-forward; the GRU's is --streams x --seq-len)",
    )
    parser.add_argument(
        "--learning-rate", type=cli.positive_float, default=2.5e-4, help="Adam learning rate"
    )
    parser.add_argument(
        "--validation-fraction",
        type=cli.fraction,
        default=0.1,
        help="share of demos held out whole for the validation loss (early stopping)",
    )
    parser.add_argument(
        "--temperature",
        type=cli.nonnegative_float,
        default=1.0,
        help="the policy samples softmax(logits / temperature); 0 takes the argmax",
    )
    seihai.add_eval_flags(parser, 16, 2000, what="online ObtainDiamond episodes")
    video.add_capture_video_flag(parser)
    seihai.add_compute_flags(parser, threads=True)
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    args.run_name = args.run_name or seihai.default_run_name("flat_bc", args.seed)
    return args


class PolicyNetwork(nn.Module):
    """(B, T, k, 64, 64) uint8 frames and (B, T, 64) observation vectors -> (B, T, A) action logits.
    The pixel agents' three convs and fully connected layer, a vector branch joined before it, and
    an optional GRU core."""

    def __init__(
        self,
        frame_stack: int,
        n_actions: int,
        channels: list[int],
        hidden: int,
        vector_hidden: int,
        memory: str,
        prev_action_dim: int = 0,
    ):
        super().__init__()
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
        self.vector = (
            nn.Sequential(nn.Linear(64, vector_hidden), nn.ReLU()) if vector_hidden else None
        )
        # index n_actions is the start token: no action before an episode's first step
        self.prev_action = nn.Embedding(n_actions + 1, prev_action_dim) if prev_action_dim else None
        self.fc = nn.Sequential(
            nn.Linear(c3 * 4 * 4 + vector_hidden + prev_action_dim, hidden), nn.ReLU()
        )
        self.core = nn.GRU(hidden, hidden, batch_first=True) if memory == "gru" else None
        self.logits = nn.Linear(hidden, n_actions)

    def forward(
        self,
        frames: torch.Tensor,
        vector: torch.Tensor,
        prev_action: torch.Tensor,
        state: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``prev_action`` (B, T) int64: the set action taken before each step (n_actions at an
        episode's start)."""
        batch, steps = frames.shape[:2]
        features = [self.encoder(frames.flatten(0, 1).float() / 255.0)]
        if self.vector is not None:
            features.append(self.vector(vector.flatten(0, 1)))
        if self.prev_action is not None:
            features.append(self.prev_action(prev_action.flatten()))
        features = torch.cat(features, dim=1)
        hidden = self.fc(features).view(batch, steps, -1)
        if self.core is not None:
            hidden, state = self.core(hidden, state)
        return self.logits(hidden), state


def bc_loss(logits: torch.Tensor, labels: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Behaviour cloning: cross-entropy of the demonstrator's (discretized) action, over the
    unpadded steps."""
    losses = F.cross_entropy(logits.flatten(0, 1), labels.flatten(), reduction="none")
    return (losses * mask.flatten()).sum() / mask.sum().clamp(min=1)


def batch_tensors(
    data: seihai.DemoSteps, index: np.ndarray, k: int, device: torch.device
) -> tuple[torch.Tensor, ...]:
    """(frames, vectors, previous actions, labels, mask) of an (S, T) array of step indices, -1 for
    padding."""
    safe = np.maximum(index, 0)
    return (
        torch.as_tensor(data.stacks(safe, k), device=device),
        torch.as_tensor(data.vectors[safe], device=device),
        torch.as_tensor(data.prev_labels[safe], device=device),
        torch.as_tensor(data.labels[safe], device=device),
        torch.as_tensor(index >= 0, dtype=torch.float32, device=device),
    )


class FlatBCPolicy:
    """Samples set actions from softmax(logits / temperature) (argmax at 0). Keeps per-env frame
    stacks, previous actions and GRU states: ``act(obs, reset_mask, env_ids)`` takes the rows that
    start a new episode and which envs of the batch the rows are (None: all of them; a batch of
    another size starts afresh)."""

    def __init__(
        self,
        model: PolicyNetwork,
        actions: np.ndarray,
        frame_stack: int,
        temperature: float,
        seed: int,
        device: str,
    ):
        self.model, self.actions, self.temperature, self.device = (
            model.eval(),
            actions,
            temperature,
            device,
        )
        self.stack = seihai.FrameStack(frame_stack)
        hidden = model.logits.in_features if model.core is not None else 0
        # each env's GRU state and last action (len(actions) at start)
        self.memory = seihai.EnvMemory(
            state=np.zeros(hidden, dtype=np.float32), prev_action=np.int64(len(actions))
        )
        self.generator = torch.Generator(device="cpu").manual_seed(seed)

    @torch.inference_mode()
    def act(
        self,
        obs: dict[str, np.ndarray],
        reset_mask: np.ndarray | None = None,
        env_ids: np.ndarray | None = None,
    ) -> np.ndarray:
        rows, _ = self.memory.rows(len(obs["pov"]), reset_mask, env_ids)
        frames = torch.as_tensor(
            self.stack.push(obs["pov"], reset_mask, env_ids), device=self.device
        )[:, None]
        vector = torch.as_tensor(np.asarray(obs["vector"], dtype=np.float32), device=self.device)[
            :, None
        ]
        state = (
            torch.as_tensor(self.memory["state"][rows][None], device=self.device)
            if self.model.core is not None
            else None
        )
        prev_action = torch.as_tensor(self.memory["prev_action"][rows][:, None], device=self.device)
        logits, state = self.model(frames, vector, prev_action, state)
        if state is not None:
            self.memory["state"][rows] = state[0].cpu().numpy()
        logits = logits[:, 0].cpu()
        if self.temperature == 0:
            chosen = logits.argmax(dim=1)
        else:
            chosen = torch.multinomial(
                F.softmax(logits / self.temperature, dim=1), 1, generator=self.generator
            )[:, 0]
        self.memory["prev_action"][rows] = chosen.numpy()
        return self.actions[chosen.numpy()]


def load_policy(
    path: str = "artifacts/flat_bc.pt", device: str = "cpu", expect: dict[str, Any] | None = None
) -> FlatBCPolicy:
    """The trained network acting through its action set: ``act(obs, reset_mask, env_ids)``."""
    payload, meta = seihai.load_artifact(
        path, expect, script=SCRIPT, payload_keys=("model", "actions")
    )
    flags = meta["flags"]
    model = PolicyNetwork(
        flags["frame_stack"],
        len(payload["actions"]),
        flags["channels"],
        flags["hidden"],
        flags["vector_hidden"] if flags["obs_vector"] else 0,
        flags["memory"],
        flags["prev_action_dim"] if flags.get("prev_action") else 0,
    ).to(device)
    model.load_state_dict(payload["model"])
    return FlatBCPolicy(
        model, payload["actions"], flags["frame_stack"], flags["temperature"], meta["seed"], device
    )


def evaluate(
    policy: Any, env_kwargs: dict[str, Any], episodes: int, max_steps: int, seed: int
) -> dict[str, Any]:
    """Mean ObtainDiamond score (sparse rewards: each item's value the first time) of each env's
    first episode."""
    envs = mineworld.make_data_vec_env(ENV_ID, episodes, env_kwargs, max_episode_steps=max_steps)
    scores = np.zeros(episodes)
    for step in seihai.play_first_episodes(policy, envs, seed, max_steps):
        scores[step.live] += step.reward[step.live]
    envs.close()
    return {
        "mean_score": float(scores.mean()),
        "scores": scores.tolist(),
        "episodes": episodes,
        "max_steps": max_steps,
        "seed": seed,
    }


def action_set(args: argparse.Namespace, codebooks: seihai.Codebooks) -> np.ndarray:
    """(K, 64) the actions of ``--action-set``."""
    if args.action_set == "codebook":
        return codebooks.discrete_actions
    if args.action_set == "flat":
        return codebooks.flat_actions
    # the iron vocabulary lives in craft_iron.py's checkpoint (no other agent uses it)
    payload = seihai.load_artifact(
        args.craft_iron,
        {"codebook_fingerprint": codebooks.fingerprint},
        script="craft_iron.py",
        payload_keys=("centroids",),
    )[0]
    return np.concatenate([codebooks.flat_actions, payload["centroids"]]).astype(np.float32)


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Clone every ObtainDiamond demo step, stop at the lowest validation loss, save and evaluate
    the agent."""
    start = time.time()
    seihai.seed_everything(args.seed)
    torch.set_num_threads(args.threads)
    pipe = mineworld.data.make(seihai.OBTAIN_DIAMOND, data_dir=args.data_dir)
    codebooks = seihai.load_codebooks(
        args.codebooks, expect={"data_fingerprint": seihai.demos_fingerprint(args.data_dir)}
    )
    actions = action_set(args, codebooks)
    data = seihai.DemoSteps(pipe, actions)
    is_val = seihai.split_trajectories(len(data.lengths), args.validation_fraction, args.seed)
    train_demos, val_demos = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    print(
        f"{len(data.labels)} demo steps of {len(data.lengths)} demos ({len(train_demos)} train / "
        f"{len(val_demos)} validation), {len(actions)} actions ({args.action_set})"
    )

    device = torch.device(args.device)
    model = PolicyNetwork(
        args.frame_stack,
        len(actions),
        args.channels,
        args.hidden,
        args.vector_hidden if args.obs_vector else 0,
        args.memory,
        args.prev_action_dim if args.prev_action else 0,
    ).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=args.learning_rate)
    rng = np.random.default_rng(args.seed)
    seq_len = args.seq_len if args.memory == "gru" else 1
    # rows (single steps, or streams) per minibatch
    per_batch = args.batch_size if seq_len == 1 else args.streams
    writer = seihai.MetricsWriter(Path("runs") / args.run_name, vars(args))

    def minibatches(
        demos: np.ndarray, shuffle: bool, n_streams: int
    ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """(step indices (S, T), windows starting a demo (S,)): shuffled single steps for a
        feed-forward policy; for the GRU, consecutive windows of ``n_streams`` streams of whole
        demos (see seihai.DemoSteps.streams)."""
        if seq_len == 1:
            steps = np.concatenate([data.starts[d] + np.arange(data.lengths[d]) for d in demos])
            steps = rng.permutation(steps) if shuffle else steps
            for batch in np.array_split(steps, max(1, len(steps) // per_batch)):
                yield batch[:, None], np.ones(len(batch), dtype=bool)
            return
        index, first = data.streams(
            rng.permutation(demos) if shuffle else demos, n_streams, seq_len
        )
        for w in range(index.shape[1]):
            if (index[:, w] >= 0).any():  # streams that ran out of demos pad with empty windows
                yield index[:, w], first[:, w]

    def step_through(
        batch: np.ndarray, first: np.ndarray, state: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Logits, labels and mask of a minibatch; the GRU's state carried from the stream's last
        window (zeroed where a demo starts; no gradient flows back across windows)."""
        frames, vectors, prev_actions, labels, mask = batch_tensors(
            data, batch, args.frame_stack, device
        )
        if state is not None:
            state = (
                state.detach()
                * torch.as_tensor(~first, dtype=torch.float32, device=device)[None, :, None]
            )
        logits, state = model(frames, vectors, prev_actions, state)
        return logits, labels, mask, state

    def zero_state(n_streams: int) -> torch.Tensor | None:
        return (
            torch.zeros(1, n_streams, args.hidden, device=device) if args.memory == "gru" else None
        )

    def validation() -> tuple[float, float]:
        """Held-out demos' mean loss and accuracy (the GRU runs through each demo from a zero
        state)."""
        loss_sum, hits, count = 0.0, 0.0, 0.0
        model.eval()
        with torch.inference_mode():
            state = zero_state(len(val_demos))
            for batch, first in minibatches(val_demos, shuffle=False, n_streams=len(val_demos)):
                logits, labels, mask, state = step_through(batch, first, state)
                n = mask.sum().item()
                loss_sum += bc_loss(logits, labels, mask).item() * n
                hits += ((logits.argmax(-1) == labels).float() * mask).sum().item()
                count += n
        return loss_sum / max(count, 1), hits / max(count, 1)

    best_loss, best_state, best_epoch, history, updates = float("inf"), None, -1, [], 0
    for epoch in cli.progress_range(args.max_epochs, "flat_bc training"):
        model.train()
        state = zero_state(per_batch)
        for batch, first in minibatches(train_demos, shuffle=True, n_streams=per_batch):
            logits, labels, mask, state = step_through(batch, first, state)
            loss = bc_loss(logits, labels, mask)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            updates += 1
        val_loss, val_accuracy = validation()
        history.append(
            {
                "epoch": epoch,
                "train_loss": loss.item(),
                "validation_loss": val_loss,
                "validation_accuracy": val_accuracy,
                "updates": updates,
                "seconds": time.time() - start,
            }
        )
        print(
            f"epoch={epoch} updates={updates} train_loss={loss.item():.4f} "
            f"validation_loss={val_loss:.4f} validation_accuracy={val_accuracy:.3f} "
            f"SPS={int(updates * per_batch * seq_len / (time.time() - start))}"
        )
        for tag, value in (
            ("losses/bc_loss", loss.item()),
            ("losses/validation_loss", val_loss),
            ("charts/validation_accuracy", val_accuracy),
        ):
            # global_step: gradient updates (no env frames offline)
            writer.add_scalar(tag, value, updates)
        if val_loss < best_loss:
            best_loss, best_epoch = val_loss, epoch
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        elif epoch - best_epoch >= args.patience:
            break
    model.load_state_dict(best_state)
    metrics: dict[str, Any] = {
        "best_epoch": best_epoch,
        "validation_loss": best_loss,
        "validation_accuracy": history[best_epoch]["validation_accuracy"],
        "history": history,
        "n_train_demos": len(train_demos),
        "updates": updates,
        "n_actions": len(actions),
    }
    meta = seihai.provenance(
        SCRIPT, args, codebooks, env_kwargs=dict(pipe.env_kwargs), env_frames=0
    )
    seihai.save_artifact(args.out, {"model": model.state_dict(), "actions": actions}, meta)
    metrics["train_seconds"] = time.time() - start
    print(
        f"best epoch {best_epoch}: validation loss {best_loss:.4f}, accuracy "
        f"{metrics['validation_accuracy']:.3f} -> {args.out}"
    )
    if args.eval_episodes > 0:
        policy = load_policy(
            args.out, args.device, expect={"codebook_fingerprint": codebooks.fingerprint}
        )
        metrics["eval"] = evaluate(
            policy, dict(pipe.env_kwargs), args.eval_episodes, args.eval_max_steps, args.eval_seed
        )
        print(
            f"online: mean score {metrics['eval']['mean_score']:.2f} over {args.eval_episodes} "
            f"ObtainDiamond episodes of {args.eval_max_steps} steps"
        )
        writer.add_scalar("eval/mean_score", metrics["eval"]["mean_score"], updates)
    if args.capture_video:
        metrics["videos"] = video.film_evaluation(
            load_policy(args.out, args.device),
            ENV_ID,
            dict(pipe.env_kwargs),
            args,
            "flat BC",
        )
    metrics["wall_seconds"] = time.time() - start
    seihai.write_json(Path("runs") / args.run_name / "flat_bc.json", metrics)
    writer.close()
    print(f"-> {args.out} ({metrics['wall_seconds']:.1f}s)")
    return metrics


if __name__ == "__main__":
    cli.run(train, parse_args())
