"""The rooms' doors are one-way: every import of rtctl and plant_sim, parsed with `ast`
(imports inside functions included), against the layer table below (docs/architecture.md).

A module may import its own package and the packages of lower layers; the exceptions are
listed with their reason. The controller (rtctl) and the emulator (plant_sim) are peers: the
emulator uses only the shared pieces, and only the session that runs both imports the emulator.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import NamedTuple

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: rtctl's packages from the bottom up. A package imports only lower layers; packages in one
#: layer do not import each other. `rtctl` is the package's root (its version string).
LAYERS = (
    ("rtctl", "rtctl.protocol", "rtctl.recording"),     # wire format and recording format
    ("rtctl.config",),                                   # checks values against the protocol
    ("rtctl.host", "rtctl.model"),                       # process helpers; the paper's model
    ("rtctl.design",),
    ("rtctl.runtime",),
    ("rtctl.learning",),
    ("rtctl.analysis",),
    ("rtctl.logtools",),
    ("rtctl.sim",),
    ("rtctl.sweep",),
    ("rtctl.baselines", "rtctl.identify"),
    ("rtctl.commands",),
    ("rtctl.cli",),
)
RANK = {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}

#: Imports up the layers, each allowed for one module: (importing module, imported package).
UPWARD = {
    ("rtctl.runtime.daemon", "rtctl.learning"):
        "the daemon is the runtime's composition root: it builds the learner that "
        "rtctl.learning designs and loads the learned table from its file",
}

#: Where a package may use only some modules of a lower one: {(importer, package): modules}.
NARROW = {
    ("rtctl.analysis", "rtctl.design"): ("rtctl.design.reference",),   # r(t) to judge by
    ("rtctl.learning", "rtctl.runtime"): ("rtctl.runtime.controller", "rtctl.runtime.learner"),
}

#: Never imported, although lower: reading a log loads neither the runtime nor the emulator.
FORBIDDEN = {
    "rtctl.analysis": ("rtctl.runtime", "rtctl.learning", "rtctl.sim", "plant_sim"),
    "rtctl.logtools": ("rtctl.runtime", "rtctl.learning", "rtctl.sim", "plant_sim"),
}

#: The only rtctl modules that import plant_sim (named exactly).
EMULATOR_USERS = {
    "rtctl.sim.session": "the lockstep session runs controller and emulator in one process",
}

#: What plant_sim may import of rtctl: the pieces the two peers genuinely share.
EMULATOR_MAY_USE = {
    "rtctl.protocol": "the bus protocol (DBC, frame codecs) both ends speak",
    "rtctl.config": "the one configuration both ends are started with",
    "rtctl.recording": "the recording formats (the truth log's format, its ring and codec)",
    "rtctl.host": "exit codes, CLI helpers and OS realtime settings of both programs",
    "rtctl.model": "the paper's model, until the emulator's independent physics lands",
    "rtctl.design.schedule": "the schedule file format (`plant-sim open-loop` plays one)",
    "rtctl.design.playback": "an orbit schedule's rows by angle (`plant-sim open-loop` plays "
                             "one at the nominal speed, as the loop would)",
    "rtctl.design.reference": "the reference r(t) the open-loop tracking error is judged by",
}


class Import(NamedTuple):
    path: Path
    line: int
    module: str      # the importing module
    target: str      # the imported module (or package)

    def __str__(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}: {self.module} imports {self.target}"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_module(name: str) -> bool:
    base = ROOT.joinpath(*name.split("."))
    return base.with_suffix(".py").exists() or (base / "__init__.py").exists()


def imports_of(path: Path) -> list[Import]:
    """Every import of rtctl or plant_sim in one file, at any depth (functions included);
    `from package import module` names the module."""
    module = module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            names = [f"{base}.{a.name}" if _is_module(f"{base}.{a.name}") else base
                     for a in node.names]
        else:
            continue
        out += [Import(path, node.lineno, module, n) for n in dict.fromkeys(names)
                if n.split(".")[0] in ("rtctl", "plant_sim")]
    return out


def all_imports() -> list[Import]:
    files = sorted(p for top in ("rtctl", "plant_sim") for p in ROOT.joinpath(top).rglob("*.py"))
    return [imp for f in files for imp in imports_of(f)]


def package_of(module: str) -> str:
    """`rtctl.<package>` (or `rtctl`, or `plant_sim`) of a module name."""
    parts = module.split(".")
    return parts[0] if parts[0] == "plant_sim" or len(parts) == 1 else ".".join(parts[:2])


def within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def rtctl_violation(imp: Import) -> str | None:
    """Why an import from an rtctl module breaks the table (None if it does not)."""
    src, dst = package_of(imp.module), package_of(imp.target)
    if dst == "plant_sim":
        return None if imp.module in EMULATOR_USERS else "only the session imports plant_sim"
    if src == dst:
        return None
    if any(within(imp.target, f) for f in FORBIDDEN.get(src, ())):
        return f"{src} must not import {dst}"
    if src not in RANK or dst not in RANK:
        return f"{src if src not in RANK else dst} has no layer in tests/test_doors.py"
    if RANK[dst] >= RANK[src] and (imp.module, dst) not in UPWARD:
        return f"{dst} is not below {src}"
    allowed = NARROW.get((src, dst))
    if allowed and not any(within(imp.target, a) for a in allowed):
        return f"{src} may use only {', '.join(allowed)} of {dst}"
    return None


def emulator_violation(imp: Import) -> str | None:
    """Why an import from a plant_sim module breaks the table (None if it does not)."""
    if package_of(imp.target) == "plant_sim":
        return None
    if any(within(imp.target, shared) for shared in EMULATOR_MAY_USE):
        return None
    return "plant_sim may use only " + ", ".join(EMULATOR_MAY_USE)


def test_the_doors_are_one_way():
    found = all_imports()
    assert len(found) > 100          # the parser saw the tree (it holds several hundred)
    bad = []
    for imp in found:
        why = (emulator_violation(imp) if package_of(imp.module) == "plant_sim"
               else rtctl_violation(imp))
        if why:
            bad.append(f"{imp}: {why}")
    if bad:
        pytest.fail("imports against the layer table:\n" + "\n".join(bad), pytrace=False)


def test_every_exception_is_still_needed():
    """An exception nobody uses any more is a door left open: remove it."""
    found = all_imports()
    for module, pkg in UPWARD:
        assert any(i.module == module and package_of(i.target) == pkg for i in found), \
            f"UPWARD ({module}, {pkg}) is unused"
    for module in EMULATOR_USERS:
        assert any(i.module == module and package_of(i.target) == "plant_sim"
                   for i in found), f"EMULATOR_USERS {module} imports no plant_sim"


def test_every_package_has_a_layer():
    packages = {package_of(module_name(p)) for p in ROOT.joinpath("rtctl").rglob("*.py")}
    assert packages - set(RANK) == set(), "rtctl packages missing from LAYERS"


@pytest.mark.parametrize(("module", "target", "broken"), [
    ("rtctl.logtools.source", "plant_sim.truthlog", True),
    ("rtctl.logtools.report", "rtctl.sim.metrics", True),
    ("rtctl.logtools.report", "rtctl.runtime.loop", True),
    ("rtctl.runtime.loop", "rtctl.learning", True),
    ("rtctl.learning.design", "rtctl.runtime.loop", True),
    ("rtctl.analysis.metrics", "rtctl.design.nonlinear", True),
    ("rtctl.model.rod", "rtctl.design.schedule", True),
    ("rtctl.host.cli", "rtctl.design.schedule", True),
    ("rtctl.host.cli", "rtctl.model", True),
    ("rtctl.commands.inspect_cmd", "plant_sim.truthlog", True),
    ("rtctl.logtools.source", "rtctl.recording.truth_format", False),
    ("rtctl.runtime.daemon", "rtctl.learning", False),
    ("rtctl.sim.session", "plant_sim.node", False),
])
def test_the_rules_catch_the_old_doors(module, target, broken):
    """The table refuses the imports this layout removed (so the main test can fail)."""
    assert (rtctl_violation(Import(ROOT / "x.py", 1, module, target)) is not None) == broken


@pytest.mark.parametrize(("target", "broken"), [
    ("rtctl.commands.common", True),
    ("rtctl.runtime.realtime", True),
    ("rtctl.design.nonlinear", True),
    ("rtctl.host.realtime", False),
    ("rtctl.design.schedule", False),
])
def test_the_emulator_rules(target, broken):
    imp = Import(ROOT / "x.py", 1, "plant_sim.cli", target)
    assert (emulator_violation(imp) is not None) == broken
