"""A learned shield: which actions end an episode without reward, learned from the hierarchy's own
episodes (past the paper).

The paper's agents learn only from demonstrations, and the demonstrators never die. In mineworld an
episode ends early where the agent walks into lava (MineRL's episodes end at death too), and the
search agents past the paper, which roam the deep stone where the lava is, lose many of their
episodes that way (docs/findings.md). Nothing in the demos says which steps are fatal; the
hierarchy's own episodes do: every episode that ends before its step limit without being paid ends
on a fatal action.

run_hierarchy.py plays the hierarchy from ordinary resets on training worlds (neither the tuning
nor the reporting ones) and keeps, from every episode that ended that way, its last steps, and a
sample of all the others (``--rollouts``, a file of (grey pov, codebook action, ended) rows). This
script fits a critic to them, the probability that action ``a`` in state ``s`` ends the episode,

    D(s, a) = sigmoid(f(s)[a]),  f: DigStone's three convs and two fully connected layers,
    loss = BCE(D(s, a_taken), ended), the fatal rows weighted up to the others' total,

and the hierarchy plays behind it as a shield (Alshiekh et al., 2018, "Safe Reinforcement
Learning via Shielding", with the shield learned, as Srinivasan et al.'s 2020 safety critic is):
an action with D above ``--threshold`` is replaced by the nearest codebook action (in the
obfuscated action space) with D at most the threshold. Nothing is decoded; the critic sees what
the agents see, the grey pov.

At the end it reports, on the episodes held out whole (``--validation-fraction``), the share of
fatal actions the shield would have stopped and the share of the other actions it would have
replaced.

    python run_hierarchy.py --methods "SEIHAI (iron search)" --shield  # records, then fits this
    python shield.py --rollouts artifacts/endings.npz   # the fit alone -> artifacts/shield.pt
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
from mineworld import cli

SCRIPT = "shield.py"
ROLLOUT_KEYS = ("frames", "action", "ended", "episode")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    seihai.add_run_flags(
        parser,
        "shield",
        "artifacts/shield.pt",
        seeds="numpy, torch and the split",
        out_help="where to write the shield",
        data=False,  # it learns from the hierarchy's own episodes, not the demos
    )
    parser.add_argument(
        "--rollouts",
        type=str,
        default="artifacts/endings.npz",
        help="the hierarchy's episodes, written by run_hierarchy.py (record_endings)",
    )
    parser.add_argument(
        "--threshold",
        type=cli.fraction,
        default=0.9,
        help="the shield replaces an action whose probability of ending the episode is above this "
        "(default 0.9)",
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
        "--epochs", type=cli.positive_int, default=30, help="passes over the training rows"
    )
    parser.add_argument("--batch-size", type=cli.positive_int, default=256, help="minibatch size")
    parser.add_argument(
        "--learning-rate", type=cli.positive_float, default=3e-4, help="Adam learning rate"
    )
    parser.add_argument(
        "--validation-fraction",
        type=cli.fraction,
        default=0.2,
        help="share of the recorded episodes held out whole for the shield's rates",
    )
    seihai.add_compute_flags(parser, threads=True)
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    args.run_name = args.run_name or seihai.default_run_name("shield", args.seed)
    return args


class EndCritic(nn.Module):
    """(B, 1, 64, 64) uint8 grey frames -> (B, A) logits of each codebook action ending the
    episode: DigStone's three convs and two fully connected layers."""

    def __init__(self, n_actions: int, channels: list[int], hidden: int):
        super().__init__()
        c1, c2, c3 = channels
        self.network = nn.Sequential(
            nn.Conv2d(1, c1, 8, stride=4),
            nn.ReLU(),  # 64 -> 15
            nn.Conv2d(c1, c2, 4, stride=2),
            nn.ReLU(),  # -> 6
            nn.Conv2d(c2, c3, 3, stride=1),
            nn.ReLU(),  # -> 4
            nn.Flatten(),
            nn.Linear(c3 * 4 * 4, hidden),
            nn.ReLU(),
            nn.Linear(hidden, n_actions),
        )

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.network(frames.float() / 255.0)


def end_loss(
    logits: torch.Tensor, action: torch.Tensor, ended: torch.Tensor, fatal_weight: torch.Tensor
) -> torch.Tensor:
    """Binary cross-entropy of the taken action's logit against whether it ended the episode."""
    taken = logits.gather(1, action[:, None])[:, 0]
    return nn.functional.binary_cross_entropy_with_logits(taken, ended, pos_weight=fatal_weight)


class Shield:
    """``shield(obs, action)``: each row's action, or, where the critic gives it a probability above
    ``threshold`` of ending the episode, the nearest codebook action at most at the threshold (the
    row's action unchanged if there is none). ``replaced`` counts the replacements."""

    def __init__(self, model: EndCritic, codebook: np.ndarray, threshold: float, device: str):
        self.model, self.codebook, self.threshold, self.device = (
            model.eval(),
            codebook,
            threshold,
            device,
        )
        self.replaced = 0

    @torch.inference_mode()
    def __call__(self, obs: dict[str, np.ndarray], action: np.ndarray) -> np.ndarray:
        frames = torch.as_tensor(seihai.grey(np.asarray(obs["pov"]))[:, None], device=self.device)
        unsafe = torch.sigmoid(self.model(frames)).cpu().numpy() > self.threshold  # (B, A)
        distance = seihai.codebook_distances(action, self.codebook)  # (B, A)
        index = distance.argmin(axis=1)  # each row's action as the critic knows it
        stop = np.flatnonzero(unsafe[np.arange(len(index)), index] & ~unsafe.all(axis=1))
        if stop.size == 0:
            return action
        distance = np.where(unsafe[stop], np.inf, distance[stop])
        action = action.copy()
        action[stop] = self.codebook[distance.argmin(axis=1)]
        self.replaced += stop.size
        return action


def save_rollouts(
    path: str | Path, rows: dict[str, np.ndarray], meta: dict[str, Any]
) -> dict[str, Any]:
    """Write a rollouts file (``rows`` by ROLLOUT_KEYS; ``meta`` with at least ``episodes`` and
    ``env_frames``) atomically, and return its meta, with the rows' fingerprint added."""
    return seihai.save_rows(path, rows, meta)


def load_rollouts(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(rows, meta) of a rollouts file (save_rollouts; hierarchy.play.record_endings)."""
    return seihai.load_rows(
        path,
        ROLLOUT_KEYS,
        "hierarchy.play.record_endings",
        "run_hierarchy.py records it (a hierarchy with the shield)",
    )


def evaluate(
    model: EndCritic, rows: dict[str, np.ndarray], index: np.ndarray, threshold: float, device: str
) -> dict[str, float]:
    """On the rows ``index``: the share of fatal actions the critic puts above ``threshold``
    (stopped) and the share of the others it does (replaced needlessly)."""
    with torch.no_grad():
        above = []
        for chunk in np.array_split(index, max(1, len(index) // 2048)):
            logits = model(torch.as_tensor(rows["frames"][chunk][:, None], device=device))
            taken = logits.gather(1, torch.as_tensor(rows["action"][chunk], device=device)[:, None])
            above.append(torch.sigmoid(taken[:, 0]).cpu().numpy() > threshold)
    above, ended = np.concatenate(above), rows["ended"][index]
    return {
        "fatal_rows": int(ended.sum()),
        "stopped": float(above[ended].mean()) if ended.any() else float("nan"),
        "replaced_needlessly": float(above[~ended].mean()) if (~ended).any() else float("nan"),
    }


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Fit the critic to the recorded episodes, save the shield; returns the metrics."""
    start = time.time()
    seihai.seed_everything(args.seed)
    torch.set_num_threads(args.threads)
    codebooks = seihai.load_codebooks(args.codebooks)
    rows, recorded = load_rollouts(args.rollouts)
    seihai.check_provenance(
        recorded, {"codebook_fingerprint": codebooks.fingerprint}, args.rollouts
    )
    held_out = seihai.split_trajectories(recorded["episodes"], args.validation_fraction, args.seed)
    is_val = held_out[rows["episode"]]
    train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    ended = rows["ended"]
    print(
        f"{len(ended)} rows of {recorded['episodes']} episodes ({int(ended.sum())} fatal): "
        f"{len(train_idx)} train / {len(val_idx)} validation"
    )
    if not ended[train_idx].any():
        print("no training episode ended early: the shield will stop next to nothing")

    device = torch.device(args.device)
    model = EndCritic(len(codebooks.discrete_actions), args.channels, args.hidden).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=args.learning_rate)
    fatal = ended[train_idx]
    # the few fatal rows weigh as much as all the others together
    fatal_weight = torch.tensor((~fatal).sum() / max(1, fatal.sum()), device=device)
    frames, actions = torch.as_tensor(rows["frames"][:, None]), torch.as_tensor(rows["action"])
    targets = torch.as_tensor(ended, dtype=torch.float32)
    rng = np.random.default_rng(args.seed)
    writer = seihai.MetricsWriter(Path("runs") / args.run_name, vars(args))
    history, updates = [], 0
    for epoch in cli.progress_range(args.epochs, "shield training"):
        model.train()
        for batch in np.array_split(
            rng.permutation(train_idx), max(1, len(train_idx) // args.batch_size)
        ):
            loss = end_loss(
                model(frames[batch].to(device)),
                actions[batch].to(device),
                targets[batch].to(device),
                fatal_weight,
            )
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            updates += 1
        model.eval()
        rates = evaluate(model, rows, val_idx, args.threshold, args.device)
        history.append({"epoch": epoch, "loss": loss.item(), **rates})
        print(
            f"epoch {epoch:3d} loss {loss.item():.4f}, validation: stopped "
            f"{rates['stopped']:.1%} of {rates['fatal_rows']} fatal actions, replaced "
            f"{rates['replaced_needlessly']:.2%} of the others"
        )
        for tag in ("stopped", "replaced_needlessly"):
            # global_step: gradient updates (the env frames were spent recording the rollouts)
            writer.add_scalar(f"charts/validation_{tag}", rates[tag], updates)
        writer.add_scalar("losses/end_loss", loss.item(), updates)
    meta = seihai.provenance(
        SCRIPT,
        args,
        codebooks,
        env_frames=int(recorded["env_frames"]),
        rollouts_fingerprint=recorded["fingerprint"],
    )
    seihai.save_artifact(
        args.out, {"model": model.state_dict(), "codebook": codebooks.discrete_actions}, meta
    )
    metrics = {
        "env_frames": int(recorded["env_frames"]),
        "history": history,
        "n_train": len(train_idx),
        "n_validation": len(val_idx),
        "wall_seconds": time.time() - start,
    }
    seihai.write_json(Path("runs") / args.run_name / "shield.json", metrics)
    writer.close()
    print(f"env_frames={metrics['env_frames']} -> {args.out} ({metrics['wall_seconds']:.1f}s)")
    return metrics


def load_policy(
    path: str = "artifacts/shield.pt", device: str = "cpu", expect: dict[str, Any] | None = None
) -> Shield:
    """Load a trained shield; ``expect`` (e.g. ``{"codebook_fingerprint": ...}``) must match what
    made it."""
    payload, meta = seihai.load_artifact(
        path, expect, script=SCRIPT, payload_keys=("model", "codebook")
    )
    flags = meta["flags"]
    model = EndCritic(len(payload["codebook"]), flags["channels"], flags["hidden"]).to(device)
    model.load_state_dict(payload["model"])
    return Shield(model, payload["codebook"], flags["threshold"], device)


if __name__ == "__main__":
    cli.run(train, parse_args())
