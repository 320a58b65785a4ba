"""What a pipeline stage cannot beat on this machine (bench.py's limits): each component's network
alone (a gradient step of its script's own network and loss with Adam on random tensors of its
batch shape, or a forward pass per row as it acts), the world's own batched reset and step, and the
scripted demonstrator. A limit is the fastest of TIMED_BLOCKS timed blocks: the least disturbed on
a shared machine."""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

import choptree
import craft_iron
import craft_wooden
import digstone
import finetune_search
import flat_bc
import mineworld
import mineworld.data
import random_search
import scheduler
import search_ore
import seihai
from hierarchy.components import BASELINES, CODEBOOKS, HIERARCHIES, Component
from hierarchy.pipeline import CHOICE, Pipeline, method_spec
from mineworld.data import DATASET_FILE, METADATA_FILE
from mineworld.demonstrator import play_episode
from mineworld.demos import episode_seeds
from mineworld.obfuscation import ACTION_HIGH, ACTION_LOW

# task -> its dataset
DEMONSTRATIONS = {"Treechop": seihai.TREECHOP, "ObtainDiamond": seihai.OBTAIN_DIAMOND}


def possible_components() -> dict[str, Component]:
    """Every component a pipeline can make, by stage name: the codebooks, the baselines, and each
    hierarchy's agents and scheduler under every choice among its candidates (a self-imitating
    hierarchy's retrained agents and a fine-tuned one's agents too)."""
    found = {c.name: c for c in (CODEBOOKS, *BASELINES.values())}
    most = 1 + max(len(spec.alternatives) for spec in HIERARCHIES.values())
    for method in HIERARCHIES:
        for chosen in range(most):
            try:
                spec = method_spec(method, {CHOICE: {"chosen": chosen}})
            except IndexError:  # fewer candidates than that
                continue
            found.update((c.name, c) for c in (*spec.agents, spec.scheduler))
    return found


COMPONENTS = possible_components()
TIMED_BLOCKS = 5


def seconds_per_call(call: Callable[[], Any], calls: int) -> float:
    """Seconds per call of ``call``: the fastest of TIMED_BLOCKS timed blocks of
    ``calls / TIMED_BLOCKS`` calls, after one untimed warm-up call (the limit is what the machine
    can do, so the least disturbed block counts)."""
    call()
    per_block, best = max(1, calls // TIMED_BLOCKS), math.inf
    for _ in range(TIMED_BLOCKS):
        start = time.perf_counter()
        for _ in range(per_block):
            call()
        best = min(best, (time.perf_counter() - start) / per_block)
    return best


def random_frames(batch: int, frame_stack: int) -> torch.Tensor:
    """(batch, frame_stack, 64, 64) uint8 frames, what the pixel networks take (a stack of grey
    frames, or search_ore.py --colour's three RGB planes)."""
    return torch.randint(0, 256, (batch, frame_stack, 64, 64), dtype=torch.uint8)


def random_vectors(batch: int) -> torch.Tensor:
    """(batch, 64) float32 observation vectors in the VectorObf box, what the MLPs take."""
    return torch.empty(batch, 64).uniform_(-1.2, 1.2)


def larmi_step_seconds(
    module: str, flags: dict[str, Any], codebook: np.ndarray, calls: int
) -> float:
    """Seconds per gradient step of a LarMI script's update alone (digstone.py's or search_ore.py's
    own network, margins and loss, Adam) at its flags' batch shape."""
    torch.set_num_threads(flags["threads"])
    batch = flags["batch_size"]
    if module == "digstone":
        k = flags["frame_stack"]
        model = digstone.QNetwork(
            k, len(codebook), flags["channels"], flags["hidden"], seihai.recorded_precision(flags)
        )
        margins = digstone.margin_matrix(codebook, flags["margin"], flags["margin_by_distance"])
        loss_of = digstone.larmi_loss
    else:
        k = search_ore.input_channels(flags)
        model = search_ore.QNetwork(len(codebook), flags["channels"], flags["hidden"], k)
        margins, loss_of = (
            search_ore.margin_matrix(codebook, flags["margin"]),
            search_ore.larmi_loss,
        )
    optimizer = torch.optim.Adam(model.parameters(), lr=flags["learning_rate"])
    frames, actions = random_frames(batch, k), torch.randint(len(codebook), (batch,))

    def step() -> None:
        loss = loss_of(model(frames), actions, margins)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    return seconds_per_call(step, calls)


def dqfd_step_seconds(
    flags: dict[str, Any], acting: dict[str, Any], codebook: np.ndarray, calls: int
) -> float:
    """Seconds per gradient step of finetune_search.py's update alone (the init agent's network,
    ``acting`` its flags, as online and target network; the script's own dqfd_loss on the own
    steps and their successors and on the demo steps, backward, Adam) at its flags' batch shape."""
    torch.set_num_threads(flags["threads"])
    batch = flags["batch_size"]
    k = search_ore.input_channels(acting)
    model, target = (
        search_ore.QNetwork(len(codebook), acting["channels"], acting["hidden"], k)
        for _ in range(2)
    )
    optimizer = torch.optim.Adam(model.parameters(), lr=flags["learning_rate"])
    margins = search_ore.margin_matrix(codebook, flags["margin"])
    own, demo, successor = (random_frames(batch, k) for _ in range(3))
    actions = torch.randint(len(codebook), (batch,))
    returns, discount = torch.zeros(batch), torch.full((batch,), flags["gamma"] ** flags["n_step"])
    blocked = torch.zeros(len(codebook), dtype=torch.bool)

    def step() -> None:
        td_loss, margin_loss, _ = finetune_search.dqfd_loss(
            model,
            target,
            own,
            actions,
            successor,
            returns,
            discount,
            demo,
            actions,
            margins,
            blocked,
        )
        loss = td_loss + flags["margin_weight"] * margin_loss
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    return seconds_per_call(step, calls)


def sqil_step_seconds(flags: dict[str, Any], n_actions: int, calls: int) -> float:
    """Seconds per gradient step of choptree.py's SQIL update alone (target forward on the next
    stacks, forward, reconstruction, backward, Adam) at its flags' batch shape, on its threads, in
    shards where it trained so; global RNGs are untouched."""
    args = choptree.recorded_flags(flags)
    pool = seihai.data_parallel_pool(args)
    with torch.random.fork_rng(devices=[]):
        q_network, target_network = (
            choptree.make_network(args, n_actions),
            choptree.make_network(args, n_actions),
        )
        optimizer = choptree.make_optimizer(q_network, args)
        b, k = args.batch_size, args.frame_stack
        batch = choptree.Batch(
            random_frames(b, k),
            random_vectors(b),
            torch.randint(0, n_actions, (b,)),
            (torch.arange(b) < b // 2).float(),
            random_frames(b, k),
            random_vectors(b),
            torch.zeros(b),
        )
        seconds = seconds_per_call(
            lambda: choptree.gradient_step(q_network, target_network, optimizer, batch, args, pool),
            calls,
        )
    if pool is not None:
        pool.shutdown()
        torch.set_num_threads(args.threads)
    return seconds


def bc_sequences(flags: dict[str, Any]) -> tuple[int, int]:
    """(sequences, steps per sequence) of one flat_bc.py minibatch: single steps, or --seq-len
    windows (GRU)."""
    if flags["memory"] == "gru":
        return flags["streams"], flags["seq_len"]
    return flags["batch_size"], 1


def bc_step_seconds(flags: dict[str, Any], n_actions: int, calls: int) -> float:
    """Seconds per gradient step of flat_bc.py's update alone (its PolicyNetwork on frames and
    vectors, the masked cross-entropy, Adam) at its flags' batch shape."""
    torch.set_num_threads(flags["threads"])
    (sequences, seq_len), k = bc_sequences(flags), flags["frame_stack"]
    model = flat_bc.PolicyNetwork(
        k,
        n_actions,
        flags["channels"],
        flags["hidden"],
        flags["vector_hidden"] if flags["obs_vector"] else 0,
        flags["memory"],
        flags["prev_action_dim"] if flags["prev_action"] else 0,
    )
    optimizer = torch.optim.Adam(model.parameters(), lr=flags["learning_rate"])
    frames = random_frames(sequences * seq_len, k).view(sequences, seq_len, k, 64, 64)
    vectors, mask = (
        random_vectors(sequences * seq_len).view(sequences, seq_len, 64),
        torch.ones(sequences, seq_len),
    )
    labels = torch.randint(n_actions, (sequences, seq_len))
    prev_actions = torch.randint(n_actions + 1, (sequences, seq_len))

    def step() -> None:
        loss = flat_bc.bc_loss(model(frames, vectors, prev_actions)[0], labels, mask)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    return seconds_per_call(step, calls)


def forward_seconds_per_row(
    model: torch.nn.Module, inputs: tuple[torch.Tensor, ...], threads: int, calls: int
) -> float:
    """Seconds per row of one forward pass of ``model`` on the batch ``inputs``, under
    inference_mode."""
    torch.set_num_threads(threads)
    model.eval()
    with torch.inference_mode():
        return seconds_per_call(lambda: model(*inputs), calls) / len(inputs[0])


def precision_limits(
    threads: int, calls: int, order: tuple[str, ...], rows: tuple[int, ...] = (200, 69)
) -> dict:
    """ChopTree's and DigStone's limits at each ``--precision`` of ``order``, one after another at
    the default flags: the SQIL and LarMI steps (ms; at more than one thread, the SQIL step both in
    one pass, the default, and in --threads shards) and each network's acting forward pass per row
    (us) at ``rows`` rows a call (an evaluation's whole batch, and ChopTree's mean rows a call in
    it)."""
    codebook = np.random.default_rng(0).uniform(-1.0, 1.0, (60, 64)).astype(np.float32)
    found = {}
    for precision in order:
        flags = ["--precision", precision, "--threads", str(threads)]
        sqil, larmi = vars(choptree.parse_args(flags)), vars(digstone.parse_args(flags))
        networks = {
            "choptree": choptree.make_network(choptree.recorded_flags(sqil), len(codebook)),
            "digstone": digstone.QNetwork(
                larmi["frame_stack"], len(codebook), larmi["channels"], larmi["hidden"], precision
            ),
        }
        found[precision] = {
            "choptree step ms": sqil_step_seconds(sqil, len(codebook), calls) * 1e3,
            **(
                {
                    "choptree step ms, in shards": 1e3
                    * sqil_step_seconds({**sqil, "data_parallel": True}, len(codebook), calls)
                }
                if threads > 1
                else {}
            ),
            "digstone step ms": larmi_step_seconds("digstone", larmi, codebook, calls) * 1e3,
            **{
                f"{name} acting us a row at {n}": 1e6
                * forward_seconds_per_row(
                    net, (random_frames(n, net.encoder[0].in_channels),), threads, calls
                )
                for name, net in networks.items()
                for n in rows
            },
        }
    return found


def world_seconds(
    env_id: str, env_kwargs: dict[str, Any], batch: int, steps: int, seed: int = 0
) -> dict[str, float]:
    """The world's own cost at ``batch`` envs: seconds of one batched reset and per batched step of
    uniformly random action vectors (pov rendering, obfuscation both ways and autoresets
    included)."""
    envs = mineworld.make_data_vec_env(env_id, batch, env_kwargs)
    actions = (
        np.random.default_rng(seed)
        .uniform(ACTION_LOW, ACTION_HIGH, (16, batch, 64))
        .astype(np.float32)
    )
    start = time.perf_counter()
    envs.reset(seed=seed)
    reset = time.perf_counter() - start
    turn = itertools.count()
    step = seconds_per_call(
        lambda: envs.step({"vector": actions[next(turn) % len(actions)]}), steps
    )
    envs.close()
    return {"reset_seconds": reset, "step_seconds": step}


def evaluation_limit_seconds(
    network_steps: list[tuple[int, float]], batched_steps: int, resets: int, world: dict[str, float]
) -> float:
    """Seconds an evaluation cannot beat: each (env steps, seconds per row) network's forward
    passes, plus the world's ``resets`` batched resets and ``batched_steps`` batched steps."""
    return (
        sum(steps * per_row for steps, per_row in network_steps)
        + resets * world["reset_seconds"]
        + batched_steps * world["step_seconds"]
    )


def dataset_steps(data_dir: str | Path) -> tuple[int, int]:
    """(demonstrations, steps) of the Treechop and ObtainDiamond datasets under ``data_dir``, from
    each trajectory's metadata (the Dense dataset holds the ObtainDiamond episodes again)."""
    demonstrations, steps = 0, 0
    for dataset in DEMONSTRATIONS.values():
        pipe = mineworld.data.make(dataset, data_dir=data_dir)
        for name in pipe.get_trajectory_names():
            demonstrations += 1
            steps += json.loads((Path(pipe.data_dir) / name / METADATA_FILE).read_text())[
                "duration_steps"
            ]
    return demonstrations, steps


def demonstrator_steps_per_second(data_dir: str | Path, episodes_per_task: int) -> float:
    """Steps/s of the scripted demonstrator playing in the world in one process (its policy, the
    world's step and the pov), over the first episodes of each task of the dataset (its seed and
    keys, from dataset.json)."""
    steps, start = 0, time.perf_counter()
    for task, dataset in DEMONSTRATIONS.items():
        info = json.loads(
            (
                Path(mineworld.data.make(dataset, data_dir=data_dir).data_dir) / DATASET_FILE
            ).read_text()
        )
        for index in range(episodes_per_task):
            world_seed, skill_seed = episode_seeds(info["made_with"]["seed"], task, index)
            steps += len(
                play_episode(
                    task, world_seed, skill_seed, info["obf_key"], info["texture_key"]
                ).action_vector
            )
    return steps / (time.perf_counter() - start)


def acting_network(
    name: str, artifacts: Path
) -> tuple[torch.nn.Module, Callable[[int], tuple[torch.Tensor, ...]]]:
    """The network the policy of component ``name`` runs on the rows it acts on, loaded from its
    artifact with the script's own loader, and a maker of its input batches."""
    path, module = str(artifacts / COMPONENTS[name].artifact), COMPONENTS[name].module
    if module in ("craft_wooden", "scheduler", "craft_iron"):
        mlp = {"craft_wooden": craft_wooden, "scheduler": scheduler, "craft_iron": craft_iron}[
            module
        ]
        return mlp.load_policy(path).model, lambda batch: (random_vectors(batch),)
    if module in ("search_ore", "finetune_search"):
        model = COMPONENTS[name].script.load_policy(path).model
        return model, lambda batch: (random_frames(batch, model.encoder[0].in_channels),)
    if module == "flat_bc":  # (B, 1, ...): sequences of one step
        policy = flat_bc.load_policy(path)
        return policy.model, lambda batch: (
            random_frames(batch, policy.stack.k)[:, None],
            random_vectors(batch)[:, None],
            torch.randint(len(policy.actions) + 1, (batch, 1)),
        )
    if module == "choptree":
        policy = choptree.load_policy(path)
        # --obs-vector: the network also takes the vector
        vector = policy.model.vector_branch is not None
        return (
            policy.model,
            lambda batch: (
                (random_frames(batch, policy.stack.k), random_vectors(batch))
                if vector
                else (random_frames(batch, policy.stack.k),)
            ),
        )
    policy = (
        random_search.load_policy(path).dig_stone
        if module == "random_search"
        else digstone.load_policy(path)
    )
    return policy.model, lambda batch: (random_frames(batch, policy.stack.k),)


class Limits:
    """The microbenchmarks of one pipeline run (``pipeline``: run_hierarchy's, which knows where its
    artifacts and metrics are), each measured once and kept (raw) for the JSON: a component's
    network per row at a batch size, the world at a batch size."""

    def __init__(self, pipeline: Pipeline, env_id: str, args: argparse.Namespace):
        self.artifacts, self.run_prefix, self.env_id, self.args = (
            pipeline.artifacts,
            pipeline.run_prefix,
            env_id,
            args,
        )
        self.env_kwargs = seihai.load_codebooks(pipeline.path(CODEBOOKS)).meta["env_kwargs"]
        self.raw: dict[str, Any] = {}

    def per_row(self, name: str, batch: int) -> float:
        key = f"forward seconds per row: {name} at batch {batch}"
        if key not in self.raw:
            model, inputs = acting_network(name, self.artifacts)
            self.raw[key] = forward_seconds_per_row(
                model, inputs(batch), self.args.threads, self.args.limit_calls
            )
        return self.raw[key]

    def world(self, batch: int) -> dict[str, float]:
        key = f"world seconds: {self.env_id} at batch {batch}"
        if key not in self.raw:
            self.raw[key] = world_seconds(
                self.env_id, self.env_kwargs, batch, self.args.world_steps
            )
        return self.raw[key]

    def evaluation(self, networks: list[tuple[str, int]], batch: int, batched_steps: int) -> float:
        """Limit seconds of one evaluation: ``networks`` (component, env steps it acted) at
        ``batch`` rows."""
        return evaluation_limit_seconds(
            [(steps, self.per_row(name, batch)) for name, steps in networks if steps],
            batched_steps,
            1,
            self.world(batch),
        )

    def artifact(self, name: str) -> tuple[dict[str, Any], dict[str, Any]]:
        return seihai.load_artifact(self.artifacts / COMPONENTS[name].artifact)

    def metrics(self, name: str) -> dict[str, Any]:
        """What the component's script wrote to runs/<run_name>/<script>.json (run_hierarchy's run
        names)."""
        component = COMPONENTS[name]
        path = Path("runs") / self.run_prefix / component.name / f"{component.module}.json"
        return json.loads(path.read_text())
