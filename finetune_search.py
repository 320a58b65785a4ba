"""Online fine-tuning of a search agent (past the paper): DQfD on the states its hierarchy reaches.

search_ore.py's agents learn offline, from the demonstrators' routes; the competition allowed
8,000,000 env frames. Here a search agent (SearchDiamond, the iron search) starts from its LarMI
network (``--init``) and learns from the hierarchy's own play: the pipeline plays the hierarchy
from the episode's start on training worlds and records every step an env spent in the agent's
phase (hierarchy.play.record_phase_steps: its pov, action, reward, and how the episode ended),
and this script fits the network to those steps with the loss of DQfD (Hester et al. 2018, whose
large margin is the LarMI loss the agent was cloned with):

    J(Q) = J_n(Q) + lambda * J_E(Q),
    J_n(Q) = Huber(Q(s_t, a_t) - [sum_{k<n} gamma^k r_{t+k} + gamma^n Q'(s_{t+n}, a*)]),
    a* = argmax_a Q(s_{t+n}, a),
    J_E(Q) = max_a [Q(s, a) + l(a_D, a)] - Q(s, a_D)   on the phase's demo steps,

with n-step double Q-learning on the own steps (Q' a target network, max and argmax over the
agent's allowed actions; a reward is 1 where the env paid one, as DQN clips them, or where the
hierarchy counted its phase's goal event: the iron threshold's later ores, which the sparse
rewards do not pay) and the margin on the demo steps at most ``--before-goal`` before a goal, as
search_ore.py learns them. An episode that ended by itself (the diamond, or lava), or a run of
the phase's steps that ends on a reward (the goal reached hands the env on), ends the return; the
steps within n of a time limit, or of another step out of the phase, have no target and are not
learned from.

The agent acts as search_ore.py's does (softmax(Q / temperature) among the allowed actions, with
the exploration threshold's random ones), with the init agent's temperature and schedule. A later
round starts from an agent this script made (``--init`` a fine-tuned agent) and learns from the
steps of the hierarchy that plays it, recorded on training worlds of their own.

    python finetune_search.py --init artifacts/search_diamond.pt \
        --rollouts artifacts/search_diamond_rollouts.npz   # -> search_diamond_finetuned.pt
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

import search_ore
import seihai
from mineworld import cli

SCRIPT = "finetune_search.py"
# What a rollouts file holds per step (record_phase_steps): the pov, the action's nearest codebook
# index, the sparse reward, the env, the step, whether the episode ended on it, and by itself.
ROLLOUT_KEYS = ("pov", "action", "reward", "episode", "step", "ended", "terminated")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    seihai.add_run_flags(
        parser,
        "finetune_search",
        "artifacts/search_diamond_finetuned.pt",
        seeds="numpy, torch and the minibatches",
    )
    parser.add_argument(
        "--init",
        type=str,
        default="artifacts/search_diamond.pt",
        help="the agent it starts from (network, actions, schedule and phase): a search_ore.py "
        "agent, or one this script fine-tuned in an earlier round",
    )
    parser.add_argument(
        "--rollouts",
        type=str,
        default="artifacts/search_diamond_rollouts.npz",
        help="the hierarchy's own steps in the agent's phase (hierarchy.play.record_phase_steps)",
    )
    parser.add_argument("--updates", type=cli.positive_int, default=4000, help="gradient updates")
    parser.add_argument(
        "--batch-size",
        type=cli.positive_int,
        default=64,
        help="own steps and demo steps in each minibatch (this many of each)",
    )
    parser.add_argument(
        "--learning-rate", type=cli.positive_float, default=1e-4, help="Adam learning rate"
    )
    parser.add_argument("--gamma", type=cli.fraction, default=0.99, help="discount (DQfD's)")
    parser.add_argument(
        "--n-step", type=cli.positive_int, default=10, help="steps of each return (DQfD's n)"
    )
    parser.add_argument(
        "--margin-weight",
        type=cli.nonnegative_float,
        default=1.0,
        help="lambda of the large-margin loss on the demo steps (DQfD's)",
    )
    parser.add_argument(
        "--margin", type=cli.positive_float, default=0.8, help="LarMI margin T (DQfD's, DigStone's)"
    )
    parser.add_argument(
        "--before-goal",
        type=cli.nonnegative_int,
        default=30,
        help="the demo steps of the margin loss: at most this many steps before a goal reward "
        "(search_ore.py's --before-goal; 0: every step of the phase)",
    )
    parser.add_argument(
        "--temperature",
        type=cli.nonnegative_float,
        default=None,
        help="the agent samples softmax(Q / temperature); 0 acts greedily (default: the init "
        "agent's)",
    )
    parser.add_argument(
        "--target-update",
        type=cli.positive_int,
        default=500,
        help="updates between copies of the network into the target network",
    )
    seihai.add_eval_flags(parser, 32, 3000)
    seihai.add_compute_flags(parser, threads=True)
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    args.run_name = args.run_name or seihai.default_run_name("finetune_search", args.seed)
    return args


def save_rollouts(path: str | Path, rows: dict[str, np.ndarray], meta: dict[str, Any]) -> dict:
    """Write a rollouts file (``rows`` by ROLLOUT_KEYS; ``meta`` with at least ``episodes`` and
    ``env_frames``) atomically, uncompressed (gigabytes of povs); returns its meta with the rows'
    fingerprint added."""
    return seihai.save_rows(path, rows, meta, compress=False)


def load_rollouts(
    path: str | Path, meta_only: bool = False
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(rows, meta) of a rollouts file (save_rollouts); with ``meta_only`` no rows are read (they
    can be gigabytes)."""
    return seihai.load_rows(
        path,
        ROLLOUT_KEYS,
        "hierarchy.play.record_phase_steps",
        "run_hierarchy.py records it (a fine-tuned method)",
        meta_only,
    )


def n_step_targets(
    rows: dict[str, np.ndarray], n: int, gamma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For rows sorted by (episode, step): (N,) the indices of the rows learned from, the row n
    steps on that each bootstraps from (-1: none), its discount gamma^n (0: none), and the
    discounted sum of its n rewards (each clipped to 1). A run of rows is one env's consecutive
    steps in the phase; a row within n steps of its run's end bootstraps from nothing where the
    episode ended by itself there or the run ends on a reward (the phase's goal: the diamond ends
    the episode, the iron threshold's ore hands the env on), and is not learned from where it
    ended otherwise (a time limit, or a step out of the phase)."""
    episode, step = rows["episode"], rows["step"]
    count = len(step)
    # each row's run: its env's consecutive steps
    breaks = np.ones(count, dtype=bool)
    breaks[1:] = (episode[1:] != episode[:-1]) | (step[1:] != step[:-1] + 1)
    run = np.cumsum(breaks) - 1
    run_end = np.flatnonzero(np.append(breaks[1:], True))[run]  # each row's run's last row
    reward = (rows["reward"] > 0).astype(np.float32)
    # the return ends there: the episode ended by itself, or the run ends on its goal's reward
    return_ends = rows["terminated"][run_end] | (reward[run_end] > 0)
    returns, alive = np.zeros(count, np.float32), np.ones(count, dtype=bool)
    for k in range(n):
        ahead = np.arange(count) + k
        inside = alive & (ahead <= run_end)
        returns[inside] += gamma**k * reward[ahead[inside]]
        alive = inside
    bootstrap = np.arange(count) + n
    has_next = bootstrap <= run_end
    learned = has_next | return_ends
    return (
        np.flatnonzero(learned),
        np.where(has_next, bootstrap, -1)[learned],
        np.where(has_next, gamma**n, 0.0).astype(np.float32)[learned],
        returns[learned],
    )


def dqfd_loss(
    model: search_ore.QNetwork,
    target: search_ore.QNetwork,
    frames: torch.Tensor,
    actions: torch.Tensor,
    successors: torch.Tensor,
    returns: torch.Tensor,
    discount: torch.Tensor,
    demo_frames: torch.Tensor,
    demo_actions: torch.Tensor,
    margins: torch.Tensor,
    blocked: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(J_n, J_E, Q(s_t, a_t)) of a minibatch: the n-step double-Q Huber loss on the own steps
    (``successors`` the frames n steps on, ``discount`` gamma^n or 0 where there is none; the next
    action is the online network's best among the allowed ones, ``blocked`` the others, valued by
    ``target``) and the LarMI margin on the demo steps."""
    taken = model(frames).gather(1, actions[:, None])[:, 0]
    with torch.no_grad():
        best = model(successors).masked_fill(blocked, -torch.inf).argmax(1, keepdim=True)
        goal = returns + discount * target(successors).gather(1, best)[:, 0]
    td_loss = F.smooth_l1_loss(taken, goal)
    margin_loss = search_ore.larmi_loss(model(demo_frames), demo_actions, margins)
    return td_loss, margin_loss, taken


def init_network(
    payload: dict[str, Any], acting: dict[str, Any], device: str | torch.device
) -> search_ore.QNetwork:
    """The init agent's network (search_ore.QNetwork, built from its flags ``acting``) holding the
    weights of ``payload``."""
    model = search_ore.QNetwork(
        len(payload["codebook"]),
        acting["channels"],
        acting["hidden"],
        search_ore.input_channels(acting),
    ).to(device)
    model.load_state_dict(payload["model"])
    return model


def load_policy(
    path: str = "artifacts/search_diamond_finetuned.pt",
    device: str = "cpu",
    expect: dict[str, Any] | None = None,
) -> search_ore.SearchPolicy:
    """Load a fine-tuned agent, acting with the schedule of the agent it started from; ``expect``
    must match what made it."""
    payload, meta = seihai.load_artifact(
        path,
        expect,
        script=SCRIPT,
        payload_keys=("model", "codebook", "allowed"),
        meta_keys=("init_flags", "temperature"),
    )
    acting = meta["init_flags"]
    return search_ore.SearchPolicy(
        init_network(payload, acting, device),
        payload["codebook"],
        payload["allowed"],
        meta["temperature"],
        acting["start_threshold"],
        acting["steps_to_one"],
        device,
        meta["seed"],
    )


def load_init(
    path: str, expect: dict[str, Any]
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any], float]:
    """(payload, meta, search_ore.py flags, temperature) of the agent fine-tuning starts from: a
    search_ore.py agent, or one this script made (an earlier round), which carries its first
    agent's flags and the temperature it acts at."""
    payload, meta = seihai.load_artifact(
        path, expect, payload_keys=("model", "codebook", "allowed")
    )
    if meta.get("script") == SCRIPT:
        return payload, meta, meta["init_flags"], meta["temperature"]
    seihai.check_provenance(meta, {"script": search_ore.SCRIPT}, path)
    return payload, meta, meta["flags"], meta["flags"]["temperature"]


def iron_threshold_of(args: argparse.Namespace, codebooks: seihai.Codebooks) -> int:
    """The iron threshold the agent's phases are divided at: the codebooks' (as search_ore.py's)."""
    return codebooks.iron_threshold


def train(args: argparse.Namespace) -> dict[str, Any]:
    """DQfD from the init agent on the own steps and the phase's demos; save, evaluate online."""
    start = time.time()
    seihai.seed_everything(args.seed)
    torch.set_num_threads(args.threads)
    demos = seihai.load_demos(args.data_dir)
    codebooks = seihai.load_codebooks(
        args.codebooks, expect={"data_fingerprint": demos.fingerprint}
    )
    expect = {"codebook_fingerprint": codebooks.fingerprint}
    device = torch.device(args.device)
    payload, init_meta, init_flags, init_temperature = load_init(args.init, expect)
    phase = seihai.PHASES.index(init_flags["phase"])
    colour = bool(init_flags.get("colour"))
    rows, rollouts_meta = load_rollouts(args.rollouts)
    if rollouts_meta.get("phase") != init_flags["phase"]:
        raise ValueError(
            f"--rollouts {args.rollouts} holds {rollouts_meta.get('phase')} steps, the --init "
            f"agent plays {init_flags['phase']}"
        )
    # the steps in (episode, step) order, as indices: the povs (gigabytes) are not copied
    order = np.lexsort((rows["step"], rows["episode"]))
    sorted_rows = {key: rows[key][order] for key in ROLLOUT_KEYS if key != "pov"}
    learned, bootstrap, discount, returns = n_step_targets(sorted_rows, args.n_step, args.gamma)
    # a hierarchy that never reached the phase leaves nothing to learn: the init agent is kept
    updates = args.updates if learned.size else 0
    if not updates:
        print(f"--rollouts {args.rollouts}: no own step to learn from, the init network is kept")
    learned, bootstrap = order[learned], np.where(bootstrap >= 0, order[bootstrap], -1)

    def own_frames(index: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(seihai.frames_of(rows["pov"][index], colour), device=device)

    own_actions = torch.as_tensor(rows["action"])
    demo = seihai.phase_demos(demos, codebooks, phase, args.before_goal, colour)
    demo_frames, demo_actions = torch.as_tensor(demo["frames"]), torch.as_tensor(demo["action"])
    print(
        f"{len(rows['step'])} own {init_flags['phase']} steps of {rollouts_meta['episodes']} "
        f"episodes ({learned.size} with a target, {int((rows['reward'] > 0).sum())} paid), "
        f"{len(demo['action'])} demo steps"
    )

    model = init_network(payload, init_flags, device)
    target = copy.deepcopy(model).eval()
    optimizer = torch.optim.Adam(model.parameters(), lr=args.learning_rate)
    margins = search_ore.margin_matrix(codebooks.discrete_actions, args.margin).to(device)
    blocked = torch.as_tensor(~payload["allowed"], device=device)  # actions the agent never takes
    rng = np.random.default_rng(args.seed)
    writer = seihai.MetricsWriter(Path("runs") / args.run_name, vars(args))
    history = []
    td_sum = margin_sum = 0.0
    for update in cli.progress_range(updates, "finetune_search", unit="update"):
        pick = rng.integers(learned.size, size=args.batch_size)
        shown = rng.integers(len(demo_actions), size=args.batch_size)
        own = learned[pick]
        td_loss, margin_loss, taken = dqfd_loss(
            model,
            target,
            own_frames(own),
            own_actions[own].to(device),
            # rows without a successor are zeroed by their discount
            own_frames(np.maximum(bootstrap[pick], 0)),
            torch.as_tensor(returns[pick], device=device),
            torch.as_tensor(discount[pick], device=device),
            demo_frames[shown].to(device),
            demo_actions[shown].to(device),
            margins,
            blocked,
        )
        loss = td_loss + args.margin_weight * margin_loss
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        td_sum, margin_sum = td_sum + td_loss.item(), margin_sum + margin_loss.item()
        if (update + 1) % args.target_update == 0:
            target.load_state_dict(model.state_dict())
        if (update + 1) % 500 == 0 or update + 1 == updates:
            window = 500 if (update + 1) % 500 == 0 else (update + 1) % 500
            history.append(
                {
                    "update": update + 1,
                    "td_loss": td_sum / window,
                    "margin_loss": margin_sum / window,
                    "q_taken": taken.detach().mean().item(),
                }
            )
            print(
                f"global_step={update + 1} td_loss={td_sum / window:.4f} "
                f"margin_loss={margin_sum / window:.4f} q={taken.detach().mean().item():.3f} "
                f"SPS={int((update + 1) / (time.time() - start))}"
            )
            for tag in ("td_loss", "margin_loss"):
                writer.add_scalar(f"losses/{tag}", history[-1][tag], update + 1)
            writer.add_scalar("values/q_taken", history[-1]["q_taken"], update + 1)
            td_sum = margin_sum = 0.0
    temperature = init_temperature if args.temperature is None else args.temperature
    meta = seihai.provenance(
        SCRIPT,
        args,
        codebooks,
        env_kwargs=dict(demos.env_kwargs),
        env_frames=int(rollouts_meta["env_frames"]),
        iron_threshold=codebooks.iron_threshold,
        init_flags=init_flags,
        temperature=temperature,
        init_fingerprint=seihai.hash_strings([json.dumps(init_meta, sort_keys=True, default=str)]),
        rollouts_fingerprint=rollouts_meta["fingerprint"],
        # one play can record several phases' rollouts: its frames count once (hierarchy.jobs)
        rollouts_play=rollouts_meta.get("play"),
    )
    seihai.save_artifact(
        args.out,
        {key: payload[key] for key in ("codebook", "allowed")} | {"model": model.state_dict()},
        meta,
    )
    metrics: dict[str, Any] = {
        "env_frames": meta["env_frames"],
        "history": history,
        "own_steps": len(rows["step"]),
        "learned_steps": int(learned.size),
        "updates": updates,
        "demo_steps": len(demo["action"]),
        "train_seconds": time.time() - start,
    }
    if args.eval_episodes > 0:
        # the init agent as it acts, loaded by the script that made it
        init_loader = load_policy if init_meta["script"] == SCRIPT else search_ore.load_policy
        thresholds = (codebooks.log_threshold, codebooks.stone_threshold, codebooks.iron_threshold)
        metrics["eval"] = {
            label: search_ore.evaluate(
                acting,
                dict(demos.env_kwargs),
                thresholds,
                phase,
                args.eval_episodes,
                args.eval_max_steps,
                args.eval_seed,
            )
            for label, acting in (
                ("init", init_loader(args.init, args.device, expect)),
                ("finetuned", load_policy(args.out, args.device, expect)),
            )
        }
        for label, result in metrics["eval"].items():
            print(
                f"online {label}: the goal from {result['start_inventory']} within "
                f"{args.eval_max_steps} steps in {result['success_rate']:.1%} of "
                f"{args.eval_episodes} episodes"
            )
            writer.add_scalar(f"eval/{label}/success_rate", result["success_rate"], args.updates)
    metrics["wall_seconds"] = time.time() - start
    seihai.write_json(Path("runs") / args.run_name / "finetune_search.json", metrics)
    writer.close()
    print(f"env_frames={meta['env_frames']} -> {args.out} ({metrics['wall_seconds']:.1f}s)")
    return metrics


if __name__ == "__main__":
    cli.run(train, parse_args())
