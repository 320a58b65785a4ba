"""The project's shape: every top-level script is installed, and nothing in the project names a
work period or a tracker issue (comments say why in the present tense; history lives in
docs/findings.md by topic)."""

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# a work period or a tracker issue followed by its number, in prose or in a file name
HISTORY = re.compile(r"\b[Ss]ession[s-]?\s*\d|\b[Ii]ssue\s*#?\s*\d|\bissue\d")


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


def test_no_work_period_or_issue_number_is_named_in_the_project():
    named = []
    for path in tracked_files():
        relative = path.relative_to(ROOT)
        if HISTORY.search(str(relative)):
            named.append(f"{relative} (its name)")
        if path.suffix in {".py", ".md", ".toml", ".txt", ".cfg", ".json"} or path.name == "run":
            for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
                if HISTORY.search(line):
                    named.append(f"{relative}:{number}: {line.strip()[:80]}")
    assert not named, "\n".join(named[:20])
