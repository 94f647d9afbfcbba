"""A clean clone passes the README's test command: the cheap half of that promise, checked on
every run (the full one is `bash tools/clean_clone_check.sh`, which clones HEAD into a
temporary folder and runs the command there, with a fresh virtual environment).

- CI runs exactly the README's test command;
- every third-party module that rtctl, plant_sim, tests and tools import is declared in
  pyproject.toml, in the dependencies or in an extra that tools/run.sh installs;
- every file under the project's folders is tracked by git (an untracked module or data file
  works here and is missing from a clone);
- no test reads what only this checkout has (logs/.cache, a virtual environment).
"""

from __future__ import annotations

import ast
import importlib.metadata as md
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FOLDERS = ("rtctl", "plant_sim", "tests", "tools")
TEST_COMMAND = "bash tools/run.sh test"


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _requirement_name(req: str) -> str:
    return _norm(re.split(r"[\s\[<>=!~;]", req.strip(), maxsplit=1)[0])


def test_ci_runs_exactly_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    assert re.search(rf"^{re.escape(TEST_COMMAND)}(\s|$)", readme, re.M), "README"
    ci = [ln.strip() for ln in (ROOT / ".ci/run").read_text().splitlines()
          if ln.strip() and not ln.lstrip().startswith("#")]
    assert ci[-1] == TEST_COMMAND, ci


def _third_party_imports() -> dict[str, set[str]]:
    """Top-level module -> files importing it (absolute imports, stdlib and ours left out)."""
    ours = set(FOLDERS)
    found: dict[str, set[str]] = {}
    for folder in FOLDERS:
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split(".")[0]
                    if top not in sys.stdlib_module_names and top not in ours:
                        found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


def _installed_extras() -> list[str]:
    m = re.search(r'^extras="([^"]+)"', (ROOT / "tools/run.sh").read_text(), re.M)
    assert m, "tools/run.sh names the extras it installs in extras=\"...\""
    return m.group(1).split(",")


def test_every_imported_package_is_declared_where_run_sh_installs_it():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = _installed_extras()
    optional = project["optional-dependencies"]
    assert set(extras) <= set(optional), (extras, sorted(optional))
    declared = {_requirement_name(r) for r in project["dependencies"]}
    declared |= {_requirement_name(r) for e in extras for r in optional[e]}
    provides = md.packages_distributions()
    missing = {}
    for module, files in sorted(_third_party_imports().items()):
        dists = {_norm(d) for d in provides.get(module, [])}
        if not dists & declared:
            missing[module] = (sorted(dists) or ["(not installed here)"], sorted(files)[:3])
    assert not missing, f"imported but not declared for tools/run.sh: {missing}"


def test_every_project_file_is_tracked_by_git():
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout (an sdist or a copy): nothing to compare with")
    out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all", "--",
                          *FOLDERS, "docs", "pyproject.toml", "README.md", ".ci"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    untracked = [ln[3:] for ln in out.splitlines() if ln.startswith("??")]
    assert not untracked, f"a clone would lack these (git add them, or ignore them): {untracked}"


def test_no_test_reads_what_only_this_checkout_has():
    local = re.compile(r"""["'](?:logs/\.cache|\.venv|\.ci-venv)\b|RTCTL_VENV""")
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in (ROOT / "tests").rglob("*.py")
            if p.name != Path(__file__).name
            for i, line in enumerate(p.read_text().splitlines(), 1) if local.search(line)]
    assert not hits, hits
