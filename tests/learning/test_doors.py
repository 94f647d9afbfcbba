"""One-way doors of the learning split: the loop's side (rtctl.runtime) does not import the
offline learning design, except the daemon that builds the learner at start-up; the design
imports from the runtime only the controller it models and the learner it configures."""

from __future__ import annotations

import ast
from pathlib import Path

import rtctl

ROOT = Path(rtctl.__file__).parent


def imported_modules(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{alias.name}" for alias in node.names)
    return out


def test_runtime_imports_learning_only_from_the_daemon():
    offenders = [p.name for p in sorted((ROOT / "runtime").glob("*.py")) if p.name != "daemon.py"
                 and any(m == "rtctl.learning" or m.startswith("rtctl.learning.")
                         for m in imported_modules(p))]
    assert offenders == []
    assert not (ROOT / "runtime" / "learning.py").exists()


def test_learning_imports_only_the_controller_and_the_learner_from_runtime():
    allowed = {"rtctl.runtime.controller", "rtctl.runtime.learner"}
    for p in sorted((ROOT / "learning").glob("*.py")):
        used = {m.rsplit(".", 1)[0] if m.count(".") > 2 else m for m in imported_modules(p)
                if m.startswith("rtctl.runtime")}
        assert used <= allowed, (p.name, used - allowed)
