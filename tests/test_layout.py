"""The project's shape: every top-level script is installed and short enough to read in one
sitting, every component page lists its script's flags, and nothing in the project names a work
period or a tracker issue (comments say why in the present tense; history lives in
docs/findings.md by topic)."""

import argparse
import importlib
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# a work period or a tracker issue followed by its number, in prose or in a file name
HISTORY = re.compile(r"\b[Ss]ession[s-]?\s*\d|\b[Ii]ssue\s*#?\s*\d|\bissue\d|\(#\d+\)")
# a work period abbreviated in a file name, e.g. results_s12_seed_1.json
NAMED_PERIOD = re.compile(r"(?:^|[_/-])s\d+(?:[_.-]|$)")


def tracked_files() -> list[Path]:
    listed = subprocess.run(
        ["git", "-C", str(ROOT), "ls-files", "--cached", "--others", "--exclude-standard"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    return [ROOT / name for name in listed if (ROOT / name).is_file()]


def test_every_top_level_script_is_an_installed_module():
    listing = re.search(r"py-modules = \[(.*?)\]", (ROOT / "pyproject.toml").read_text(), re.S)
    installed = set(re.findall(r'"(\w+)"', listing.group(1)))
    scripts = {p.stem for p in ROOT.glob("*.py")}
    assert scripts == installed, f"installed: {sorted(installed)}, scripts: {sorted(scripts)}"


# A script a reader can hold: what is not its algorithm lives in the shared packages. choptree.py
# holds two SQIL stages, flat SQIL's inputs, the reconstruction head and the sharded step.
MOST_LINES = {"run_hierarchy.py": 500, "choptree.py": 660}
SCRIPT_LINES = 610


def test_no_top_level_script_outgrows_a_reader():
    lines = {p.name: len(p.read_text().splitlines()) for p in ROOT.glob("*.py")}
    long = {n: k for n, k in lines.items() if k > MOST_LINES.get(n, SCRIPT_LINES)}
    assert not long, f"over {SCRIPT_LINES} lines ({MOST_LINES} for these): {long}"


def test_no_work_period_or_issue_number_is_named_in_the_project():
    named = []
    for path in tracked_files():
        relative = path.relative_to(ROOT)
        if HISTORY.search(str(relative)) or NAMED_PERIOD.search(str(relative)):
            named.append(f"{relative} (its name)")
        if path.suffix in {".py", ".md", ".toml", ".txt", ".cfg", ".json"} or path.name == "run":
            for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
                if HISTORY.search(line):
                    named.append(f"{relative}:{number}: {line.strip()[:80]}")
    assert not named, "\n".join(named[:20])


def _anchor(heading: str) -> str:
    """A code host's anchor of a Markdown heading: lower case, punctuation dropped, spaces to
    hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_every_link_of_the_readme_and_the_docs_leads_somewhere():
    pages = [ROOT / "README.md", *(ROOT / "docs").rglob("*.md")]
    anchors = {
        page: {
            _anchor(line.lstrip("#"))
            for line in page.read_text().splitlines()
            if line.startswith("#")
        }
        for page in pages
    }
    broken = []
    for page in pages:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if re.match(r"[a-z]+://", target):
                continue
            path, _, anchor = target.partition("#")
            linked = (page.parent / path).resolve() if path else page
            if not linked.exists():
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and linked.suffix == ".md" and anchor not in anchors.get(linked, set()):
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such heading)")
    assert not broken, "\n".join(broken)


# The layers, lowest first: a module imports from its own layer or below, never above.
LAYERS = (
    ("mineworld",),
    ("seihai", "video"),
    (
        "discretize",
        "choptree",
        "craft_wooden",
        "digstone",
        "craft_stone",
        "random_search",
        "scheduler",
        "flat_bc",
        "craft_iron",
        "search_ore",
        "finetune_search",
        "shield",
    ),
    ("hierarchy",),
    ("run_hierarchy", "sweep_keys", "bench", "film_hierarchy", "plots"),
)
LAYER = {name: level for level, names in enumerate(LAYERS) for name in names}


def _imported(path: Path) -> set[str]:
    """The top-level names a file imports, inside functions too."""
    return {
        line.split()[1].split(".")[0]
        for line in map(str.strip, path.read_text().splitlines())
        if line.startswith(("import ", "from ")) and not line.startswith("from __future__")
    }


def test_imports_point_down():
    files = [
        *ROOT.glob("*.py"),
        *(ROOT / "mineworld").glob("*.py"),
        *(ROOT / "seihai").glob("*.py"),
        *(ROOT / "hierarchy").glob("*.py"),
    ]
    unplaced, upward = [], []
    for path in files:
        own = path.parent.name if path.parent != ROOT else path.stem
        if own not in LAYER:
            unplaced.append(str(path.relative_to(ROOT)))
            continue
        for name in _imported(path) & set(LAYER):
            if LAYER[name] > LAYER[own]:
                upward.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not unplaced, f"modules in no layer: {unplaced}"
    assert not upward, upward


def test_agent_scripts_import_no_sibling_but_to_load_its_checkpoint():
    """Within the agents' layer, a script imports another only to load that sibling's checkpoint
    (random_search: digstone; search_ore: random_search, the baseline it is compared with;
    finetune_search: search_ore, the agent it starts from)."""
    agents = set(LAYERS[2])
    siblings = {name: _imported(ROOT / f"{name}.py") & agents - {name} for name in agents}
    assert {name: s for name, s in siblings.items() if s} == {
        "random_search": {"digstone"},
        "search_ore": {"random_search"},
        "finetune_search": {"search_ore"},
    }


class _Parsed(Exception):
    """Raised in place of parsing, carrying the parser a script built."""

    def __init__(self, parser: argparse.ArgumentParser):
        self.parser = parser


def _script_flags(name: str, monkeypatch) -> set[str]:
    """The long flags of ``name``.py's parse_args, from the parser it builds."""

    def capture(parser, *args, **kwargs):
        raise _Parsed(parser)

    module = importlib.import_module(name)
    with monkeypatch.context() as patched:
        patched.setattr(argparse.ArgumentParser, "parse_args", capture)
        try:
            module.parse_args([])
        except _Parsed as parsed:
            actions = parsed.parser._actions
    return {flag for a in actions for flag in a.option_strings if flag.startswith("--")} - {
        "--help"
    }


def test_every_component_page_lists_its_script_flags(monkeypatch):
    pages = sorted((ROOT / "docs" / "components").glob("*.md"))
    assert pages
    for page in pages:
        rows = [line for line in page.read_text().splitlines() if line.startswith("| `--")]
        documented = {
            flag for row in rows for flag in re.findall(r"`(--[\w-]+)", row.split("|")[1])
        }
        flags = _script_flags(page.stem, monkeypatch)
        assert documented == flags, (
            f"{page.relative_to(ROOT)}: not in the script {sorted(documented - flags)}, "
            f"not on the page {sorted(flags - documented)}"
        )
