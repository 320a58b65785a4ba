"""Bad input, as a new user gives it: flags out of range are refused at parsing, a known failure is
one line naming the file or value (the traceback with --debug or SEIHAI_DEBUG=1), corrupt or
mismatched artifacts are rebuilt by run_hierarchy.py with a line saying why, a damaged demo is
blamed on itself, nothing good is overwritten by a refused run, and runs never share a metrics
directory."""

from __future__ import annotations

import argparse
import errno
import importlib
import io
import os
import re
import runpy
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import codebooks_in

import run_hierarchy as rh
import seihai
from hierarchy.components import AGENTS, BASELINES, HIERARCHIES, Component
from hierarchy.pipeline import Pipeline, other_flags
from mineworld import cli, data, demos

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = (
    "discretize",
    "craft_wooden",
    "craft_stone",
    "scheduler",
    "choptree",
    "digstone",
    "random_search",
    "flat_bc",
    "craft_iron",
    "search_ore",
    "run_hierarchy",
)
TOOLS = (
    "mineworld.demos",
    "mineworld.bench",
    "mineworld.calibrate",
    "mineworld.pictures",
    "mineworld.demonstrator",
)


# -------------------------------------------------------------------------------------- flags
def _parse(module: str, argv: list[str]) -> argparse.Namespace:
    """The module's parse_args(argv), or, for the mineworld tools that have none, its main(argv)
    (only ever called here with flags that stop it at parsing)."""
    mod = importlib.import_module(module)
    return mod.parse_args(argv) if hasattr(mod, "parse_args") else mod.main(argv)


def _parser(module: str) -> argparse.ArgumentParser:
    class Got(Exception):
        pass

    def grab(parser, *args, **kwargs):
        raise Got(parser)

    mod = importlib.import_module(module)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(argparse.ArgumentParser, "parse_args", grab)
        try:
            mod.parse_args([]) if hasattr(mod, "parse_args") else mod.main([])
        except Got as got:
            return got.args[0]
    raise AssertionError(module)


@pytest.mark.parametrize("module", SCRIPTS + TOOLS)
def test_every_numeric_flag_is_range_checked_and_every_flag_has_help(module):
    for action in _parser(module)._actions:
        if action.dest == "help":
            continue
        assert action.help, f"{module} {action.option_strings} has no help"
        assert action.type not in (int, float), (
            f"{module} {action.option_strings}: a bare {action.type.__name__}"
        )
    assert "--debug" in _parser(module)._option_string_actions


@pytest.mark.parametrize("module", SCRIPTS + TOOLS)
def test_every_flag_with_a_default_says_it_in_its_help(module):
    parser = _parser(module)
    formatter = parser._get_formatter()
    for action in parser._actions:
        if not action.option_strings or any(
            action.default is none for none in (None, False, argparse.SUPPRESS)
        ):
            continue
        assert "default" in formatter._get_help_string(action), (
            f"{module} {action.option_strings}: its help does not show its default"
        )


def test_help_shows_defaults_of_zero_and_not_of_none():
    demos_help = " ".join(_parser("mineworld.demos").format_help().split())
    assert "key of observations and actions (default: 0)" in demos_help
    choptree_help = " ".join(_parser("choptree").format_help().split())
    assert "parallel envs of the batched env (default: 16)" in choptree_help
    assert "(default: None)" not in choptree_help


BAD_FLAGS = [  # (module, flag, value, what the error shows): each a reported one or one of its kind
    ("choptree", "--num-envs", "0"),
    ("choptree", "--train-frequency", "0"),
    ("choptree", "--frame-skip", "0"),
    ("choptree", "--total-steps", "0"),
    ("choptree", "--total-steps", "-5"),
    ("choptree", "--batch-size", "1"),
    ("choptree", "--gamma", "1.5"),
    ("choptree", "--alpha", "0"),
    ("choptree", "--env-id", "mineworld/Nope-v0"),
    ("choptree", "--device", "gpu9"),
    ("choptree", "--run-name", "../elsewhere"),
    ("choptree", "--seed", "-1"),
    ("digstone", "--epochs", "0"),
    ("digstone", "--epochs", "-3"),
    ("digstone", "--temperature", "-1"),
    ("digstone", "--channels", "32 0 64", "'0'"),
    ("scheduler", "--validation-fraction", "-0.5"),
    ("craft_wooden", "--validation-fraction", "nan"),
    ("craft_wooden", "--learning-rate", "inf"),
    ("craft_wooden", "--eval-episodes", "-1"),
    ("craft_wooden", "--batch-size", "0"),
    ("random_search", "--steps-to-one", "0"),
    ("random_search", "--start-threshold", "1.5"),
    ("discretize", "--n-clusters", "0"),
    ("discretize", "--dp-min-share", "2"),
    ("flat_bc", "--max-epochs", "0"),
    ("flat_bc", "--seq-len", "0"),
    ("craft_stone", "--eval-start", "log=3,foo=2", "'foo=2'"),
    ("craft_stone", "--eval-start", "log=-3"),
    ("run_hierarchy", "--episodes", "0"),
    ("run_hierarchy", "--max-steps", "0"),
    ("run_hierarchy", "--max-steps", "-5"),
    ("run_hierarchy", "--episodes", "2.5"),
    ("mineworld.demos", "--treechop", "-1"),
    ("mineworld.demos", "--workers", "0"),
    ("mineworld.bench", "--steps", "0"),
    ("mineworld.calibrate", "--num-envs", "0"),
    ("mineworld.demonstrator", "--episodes", "0"),
]


@pytest.mark.parametrize(
    "module,flag,value,shown", [(*case, f"'{case[2]}'")[:4] for case in BAD_FLAGS]
)
def test_out_of_range_flags_are_refused_at_parsing_naming_flag_and_value(
    module, flag, value, shown, capsys, tmp_path
):
    argv = ["--out", str(tmp_path / "out")] if module == "mineworld.demos" else []
    with pytest.raises(SystemExit) as stop:
        _parse(module, argv + [flag, *value.split()])
    assert stop.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"error: argument {flag}: " in last and shown in last


def test_outputs_that_cannot_be_written_are_refused_at_parsing(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    for module, argv in (
        ("craft_stone", ["--out", str(tmp_path / "afile" / "cs.pt")]),
        ("craft_stone", ["--out", str(tmp_path)]),
        ("run_hierarchy", ["--artifacts", str(tmp_path / "afile")]),
        ("mineworld.demos", ["--out", str(tmp_path / "afile")]),
    ):
        with pytest.raises(SystemExit):
            _parse(module, argv)
        assert "cannot write there" in capsys.readouterr().err


def test_run_hierarchy_sizes_are_explicit_not_or_defaults():
    assert (rh.parse_args([]).episodes, rh.parse_args([]).max_steps) == (200, 6000)
    assert (rh.parse_args(["--quick"]).episodes, rh.parse_args(["--quick"]).max_steps) == (8, 1000)
    args = rh.parse_args(["--quick", "--episodes", "1", "--max-steps", "1"])
    assert (args.episodes, args.max_steps) == (1, 1)


def test_refused_flags_never_overwrite_a_good_artifact(workdir, tiny_dataset, monkeypatch):
    import craft_stone

    monkeypatch.chdir(workdir)
    good = workdir / "good.pt"
    craft_stone.train(
        craft_stone.parse_args(
            [
                "--data-dir",
                str(tiny_dataset),
                "--codebooks",
                "codebooks.npz",
                "--out",
                str(good),
                "--eval-episodes",
                "0",
            ]
        )
    )
    before = good.read_bytes()
    for script, argv in (
        ("craft_stone", ["--eval-episodes", "-1"]),
        ("choptree", ["--total-steps", "0"]),
        ("digstone", ["--epochs", "-3"]),
        ("random_search", ["--steps-to-one", "0"]),
    ):
        monkeypatch.setattr(
            sys,
            "argv",
            [
                str(ROOT / f"{script}.py"),
                "--data-dir",
                str(tiny_dataset),
                "--codebooks",
                "codebooks.npz",
                "--out",
                str(good),
                *argv,
            ],
        )
        with pytest.raises(SystemExit) as stop:
            runpy.run_path(str(ROOT / f"{script}.py"), run_name="__main__")
        assert stop.value.code == 2
    assert good.read_bytes() == before


# -------------------------------------------------------------------------------------- the handler
def _fails(error: BaseException):
    def main(args):
        raise error

    return main


def test_a_known_failure_is_one_line_naming_the_file(capsys, monkeypatch):
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)
    cases = [
        (data.DatasetError("data/x/rendered.npz: damaged"), "data/x/rendered.npz: damaged"),
        (NotADirectoryError(errno.ENOTDIR, "Not a directory", "a/b.pt"), "a/b.pt: Not a directory"),
        (
            OSError(errno.ENOSPC, "No space left on device", "runs/x.json"),
            "runs/x.json: No space left on device",
        ),
        (
            seihai.ArtifactMismatchError("art/c.npz was made for something else"),
            "art/c.npz was made for",
        ),
    ]
    for error, text in cases:
        with pytest.raises(SystemExit) as stop:
            cli.run(_fails(error), argparse.Namespace(debug=False), prog="tool.py")
        err = capsys.readouterr().err
        assert (
            stop.value.code == 1
            and err.count("\n") == 1
            and err.startswith(f"tool.py: error: {text}")
        )


def test_ctrl_c_is_one_line_and_exit_status_130(capsys, monkeypatch):
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)
    with pytest.raises(SystemExit) as stop:
        cli.run(_fails(KeyboardInterrupt()), argparse.Namespace(debug=False), prog="tool.py")
    err = capsys.readouterr().err.strip()
    assert stop.value.code == 130 and err.count("\n") == 0
    assert err.startswith("tool.py: interrupted;") and "kept" in err
    with pytest.raises(KeyboardInterrupt):
        cli.run(_fails(KeyboardInterrupt()), argparse.Namespace(debug=True))


def test_debug_flag_or_env_var_keeps_the_traceback_and_bugs_always_do(monkeypatch):
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)
    with pytest.raises(data.DatasetError):
        cli.run(_fails(data.DatasetError("x")), argparse.Namespace(debug=True))
    monkeypatch.setenv(cli.DEBUG_ENV, "1")
    with pytest.raises(data.DatasetError):
        cli.run(_fails(data.DatasetError("x")), argparse.Namespace(debug=False))
    monkeypatch.delenv(cli.DEBUG_ENV)
    with pytest.raises(KeyError):  # not bad input: a bug, whose traceback is the useful part
        cli.run(_fails(KeyError("x")), argparse.Namespace(debug=False))


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_script_main_prints_one_line_and_exits_1(script, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)
    missing = str(tmp_path / "no_data")
    argv = (
        ["--env-id", "MineRLObtainDiamondVectorObf-v0"] if script == "run_hierarchy" else []
    ) + [
        "--data-dir",
        missing,
    ]
    monkeypatch.setattr(sys, "argv", [f"{script}.py", *argv])
    with pytest.raises(SystemExit) as stop:
        runpy.run_path(str(ROOT / f"{script}.py"), run_name="__main__")
    err = capsys.readouterr().err
    assert stop.value.code == 1 and err.count("\n") == 1
    assert err.startswith(f"{script}.py: error: {missing}") and "Traceback" not in err
    assert not (tmp_path / "no_data").exists()  # refused before writing anything


@pytest.mark.filterwarnings("ignore:.*found in sys.modules:RuntimeWarning")
def test_mineworld_tools_use_the_handler_too(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)
    with demos.dataset_lock(str(tmp_path)):  # another writer holds the dataset
        monkeypatch.setattr(
            sys,
            "argv",
            ["demos.py", "--out", str(tmp_path), "--treechop", "0", "--obtain-diamond", "0"],
        )
        with pytest.raises(SystemExit) as stop:
            runpy.run_module("mineworld.demos", run_name="__main__")
    err = capsys.readouterr().err
    assert stop.value.code == 1
    assert (
        err
        == f"python -m mineworld.demos: error: {tmp_path}: another writer (pid {os.getpid()}) is "
        "writing this dataset; wait for it to finish, or write to another --out\n"
    )

    from mineworld import pictures

    def no_space(tmp: str) -> None:  # how a write() fails on a full disk: an OSError naming no file
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(
        pictures, "write_png", lambda path, image: data.atomic_write(path, no_space)
    )
    with pytest.raises(SystemExit):
        pictures.main(["--out", str(tmp_path / "docs")])
    assert capsys.readouterr().err == (
        f"python -m mineworld.pictures: error: {tmp_path / 'docs' / 'pov.png'}: No space left on "
        "device\n"
    )


# -------------------------------------------------------------------------------------- artifacts
@pytest.fixture
def workdir(tiny_codebooks, tmp_path):
    return codebooks_in(tmp_path, tiny_codebooks)


def _damage(path: Path, how: str) -> None:
    blob = path.read_bytes()
    path.write_bytes(
        {
            "truncated": blob[: len(blob) // 2],
            "empty": b"",
            "garbage": bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8)),
        }[how]
    )


@pytest.mark.parametrize("how", ["truncated", "empty", "garbage"])
def test_corrupt_codebooks_and_checkpoints_are_refused_naming_the_file(how, workdir):
    codebooks = workdir / "codebooks.npz"
    _damage(codebooks, how)
    with pytest.raises(
        seihai.CorruptArtifactError, match=rf"^{codebooks}: not readable as codebooks"
    ):
        seihai.load_codebooks(codebooks)
    checkpoint = workdir / "a.pt"
    seihai.save_artifact(checkpoint, {"weights": np.arange(3)}, {"script": "craft_stone.py"})
    _damage(checkpoint, how)
    with pytest.raises(
        seihai.CorruptArtifactError, match=rf"^{checkpoint}: not readable as a checkpoint"
    ):
        seihai.load_artifact(checkpoint, script="craft_stone.py")


def test_a_readable_file_that_is_no_checkpoint_is_refused(tmp_path):
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(seihai.CorruptArtifactError, match="not a checkpoint of this project"):
        seihai.load_artifact(tmp_path / "list.pt")


def _quick_pipeline(workdir: Path, tiny_dataset: Path) -> tuple[Pipeline, Path]:
    """A --quick pipeline on the tiny dataset, its artifacts under ``workdir`` holding only the
    codebooks."""
    artifacts = workdir / "artifacts"
    artifacts.mkdir()
    shutil.copy(workdir / "codebooks.npz", artifacts / "codebooks.npz")
    return Pipeline(tiny_dataset, artifacts, quick=True, device="cpu"), artifacts


def test_run_hierarchy_rebuilds_corrupt_artifacts_saying_why(
    workdir, tiny_dataset, capsys, monkeypatch
):
    monkeypatch.chdir(workdir)
    pipeline, artifacts = _quick_pipeline(workdir, tiny_dataset)
    craft_stone = AGENTS[seihai.CRAFT_STONE]
    (artifacts / craft_stone.artifact).write_bytes(b"")
    meta = pipeline.ensure(craft_stone, pipeline.codebooks())
    out = capsys.readouterr().out
    assert (
        f"craft_stone missing or unusable, rebuilding it: {artifacts / 'craft_stone.pt'}: "
        "not readable" in out
    )
    assert meta["script"] == "craft_stone.py" and pipeline.load(craft_stone) is not None

    _damage(artifacts / "codebooks.npz", "truncated")
    codebooks = pipeline.codebooks()
    out = capsys.readouterr().out
    assert (
        f"codebooks missing or unusable, rebuilding them: {artifacts / 'codebooks.npz'}: "
        "not readable" in out
    )
    assert seihai.load_codebooks(artifacts / "codebooks.npz").fingerprint == codebooks.fingerprint


def test_run_hierarchy_rebuilds_an_artifact_made_with_other_flags_saying_which(
    workdir, tiny_dataset, capsys, monkeypatch
):
    monkeypatch.chdir(workdir)
    pipeline, artifacts = _quick_pipeline(workdir, tiny_dataset)
    sampled = Component(
        "craft_wooden", "crafting.pt", ("--eval-episodes", "0"), flags=("--no-greedy",)
    )
    greedy = Component("craft_wooden", "crafting.pt", ("--eval-episodes", "0"), flags=("--greedy",))
    assert pipeline.ensure(sampled, pipeline.codebooks())["flags"]["greedy"] is False
    capsys.readouterr()
    assert pipeline.ensure(sampled, pipeline.codebooks())["flags"]["greedy"] is False
    assert "rebuilding" not in capsys.readouterr().out  # the same flags: used as it is

    assert pipeline.ensure(greedy, pipeline.codebooks())["flags"]["greedy"] is True
    assert (
        f"crafting missing or unusable, rebuilding it: {artifacts / 'crafting.pt'} was made with "
        "other flags (greedy: the file has False, expected True)" in capsys.readouterr().out
    )


def test_every_components_own_flags_are_read_back_from_what_its_script_records(tmp_path):
    # no training: each script's parsed flags stand in for the metadata it would record
    pipeline = Pipeline(tmp_path / "data", tmp_path / "artifacts", quick=False, device="cpu")
    components = {
        c.artifact: c for spec in HIERARCHIES.values() for c in (*spec.agents, spec.scheduler)
    } | {c.artifact: c for c in BASELINES.values()}
    with_flags = [c for c in components.values() if c.flags]
    assert {"search_iron.pt", "scheduler_paper.pt", "flat_sqil.pt"} <= {
        c.artifact for c in with_flags
    }
    for component in with_flags:
        args = component.script.parse_args(pipeline.flags(component))
        assert other_flags(component, args, vars(args)) == "", component.artifact
    search_iron = components["search_iron.pt"]
    args = search_iron.script.parse_args(pipeline.flags(search_iron))
    recorded = {**vars(args), "steps_to_one": 6000}
    del recorded["before_goal"]
    assert other_flags(search_iron, args, recorded) == (
        "before_goal: the file records no value, expected 30; "
        "steps_to_one: the file has 6000, expected 24000"
    )


def test_a_damaged_demo_is_blamed_on_the_demo_not_the_codebooks(
    workdir, tiny_dataset, tmp_path_factory
):
    import craft_stone
    import craft_wooden

    copy = tmp_path_factory.mktemp("damaged") / "data"
    shutil.copytree(tiny_dataset, copy)
    name = data.make(seihai.OBTAIN_DIAMOND, copy).get_trajectory_names()[0]
    npz = copy / seihai.OBTAIN_DIAMOND / name / data.NPZ_FILE
    flags = [
        "--data-dir",
        str(copy),
        "--codebooks",
        str(workdir / "codebooks.npz"),
        "--eval-episodes",
        "0",
        "--out",
        str(workdir / "x.pt"),
    ]
    blob = npz.read_bytes()
    npz.write_bytes(blob[:-100])  # truncated: the dataset's fingerprint changes too
    # the first checks the codebooks' fingerprint before any demo
    for script in (craft_stone, craft_wooden):
        with pytest.raises(data.DatasetError, match=rf"^{npz}: damaged \({len(blob) - 100} bytes"):
            script.train(script.parse_args(flags))
    with pytest.raises(data.DatasetError, match=rf"^{npz}: damaged"):
        Pipeline(copy, workdir, quick=True, device="cpu").codebooks()
    flipped = bytearray(blob)
    flipped[len(blob) // 2] ^= 1  # inside observation$pov: same size, same fingerprint, other bytes
    npz.write_bytes(bytes(flipped))
    with pytest.raises(data.DatasetError, match=rf"^{npz}: damaged .* sha256"):
        craft_wooden.train(craft_wooden.parse_args(flags))
    assert not (workdir / "x.pt").exists()


# -------------------------------------------------------------------------------------- run names
def test_default_run_names_are_unique_within_a_second():
    import choptree
    import discretize

    names = {choptree.parse_args([]).run_name for _ in range(5)} | {
        discretize.parse_args([]).run_name
    }
    assert len(names) == 6 and all(f"__{os.getpid()}-" in n for n in names)


def test_pipelines_with_different_artifacts_use_different_runs(tmp_path):
    a = Pipeline(tmp_path / "data", tmp_path / "a" / "artifacts", quick=True, device="cpu")
    b = Pipeline(tmp_path / "data", tmp_path / "b" / "artifacts", quick=True, device="cpu")
    same = Pipeline(
        tmp_path / "data", tmp_path / "a" / "x" / ".." / "artifacts", quick=True, device="cpu"
    )
    assert a.run_prefix != b.run_prefix and a.run_prefix == same.run_prefix
    assert a.run_prefix.startswith("artifacts-")


def test_progress_bars_only_on_a_terminal(capsys, monkeypatch):
    # under pytest (or in a log file) stderr is no terminal: no bar, nothing written
    assert list(cli.progress_range(3, "quiet")) == [0, 1, 2]
    assert capsys.readouterr() == ("", "")

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    terminal = Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    assert list(cli.progress_range(4, "craft_wooden training")) == [0, 1, 2, 3]
    drawn = terminal.getvalue()
    # tqdm's bar (drawn at most every 0.1 s): its count of 4, its rate and time left
    assert re.search(r"craft_wooden training: .*\| \d/4 \[.*<.*epoch/s\]", drawn), drawn
    assert drawn.endswith("\r")  # and cleared when done
