"""Imports point down only (DESIGN.md section 3), checked by parsing every project module.

The checker reads ``import`` statements with ``ast`` (nothing is imported or executed), resolves
relative imports to absolute module names and applies the rules below. A second test feeds it
synthetic sources with forbidden imports, so it cannot pass by finding nothing.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
PROJECT_PACKAGES = ("firmware_sim", "gcs_tools")

CORE = "firmware_sim.core"
PARAMETERS = "firmware_sim.parameters"
WIRE = "firmware_sim.wire"
MAVLINK = "firmware_sim.mavlink"
AUTOPILOT = "firmware_sim.autopilot"
PLANT = "firmware_sim.plant"
TESTING = "firmware_sim.testing"
GCS = "gcs_tools"

CORE_THIRD_PARTY = frozenset({"numpy", "numba"})
LOW_LEVEL = (PARAMETERS, WIRE, MAVLINK)
ZENOH_USERS = (WIRE, AUTOPILOT, PLANT)
GCS_MAY_USE = (CORE, PARAMETERS, WIRE)

RULE_CORE_PROJECT = "firmware_sim.core imports nothing from the project"
RULE_CORE_THIRD_PARTY = (
    "firmware_sim.core imports no third-party package but numpy and numba (stdlib is allowed)"
)
RULE_LOW_LEVEL = (
    "firmware_sim.parameters, .wire and .mavlink import from the project only "
    "firmware_sim.core and themselves"
)
RULE_PYMAVLINK = "in firmware_sim only firmware_sim.mavlink imports pymavlink (gcs_tools may, too)"
RULE_ZENOH = (
    "zenoh is imported only by firmware_sim.wire, firmware_sim.autopilot and firmware_sim.plant"
)
RULE_AUTOPILOT_PLANT = (
    "firmware_sim.autopilot must not import firmware_sim.plant, but for autopilot.main hosting "
    "firmware_sim.plant.hosted (--plant inproc)"
)
PLANT_HOST = "firmware_sim.autopilot.main"
HOSTED_PLANT = "firmware_sim.plant.hosted"
RULE_PLANT_AUTOPILOT = "firmware_sim.plant must not import firmware_sim.autopilot"
RULE_GCS = (
    "gcs_tools imports from firmware_sim only firmware_sim.core, .parameters and .wire "
    "(never firmware_sim.testing)"
)
RULE_NO_GCS = (
    "firmware_sim never imports gcs_tools (gcs_tools talks to it over MAVLink), but for "
    "firmware_sim.testing, the users' pytest plugin, which drives a vehicle with the client"
)
TEST_HARNESS = "firmware_sim.testing"
CLIENT = "gcs_tools.client"
CLIENT_LINK = "gcs_tools.client.link"
LINK_IMPORTS = (("socket", ()), ("select", ()), ("pymavlink", ("mavutil",)))
"""What opens and reads a link: these modules (or these names of them)."""
CLIENT_BUILT_ON = {
    "gcs_tools.client.link": (),
    "gcs_tools.client.telemetry": ("link",),
    "gcs_tools.client.params": ("link",),
    "gcs_tools.client.logs": ("link",),
    "gcs_tools.client.action": ("link", "telemetry"),
    "gcs_tools.client.mission": ("link", "telemetry"),
    "gcs_tools.client.faults": ("link", "params"),
    "gcs_tools.client.signing": ("link",),
}
"""The modules of the client package each concern module may import (``vehicle`` and the
package's ``__init__`` put them all together)."""
RULE_CLIENT_LINK = (
    "in gcs_tools.client only gcs_tools.client.link touches the link: it alone imports socket, "
    "select and pymavlink.mavutil"
)
RULE_CLIENT_CONCERNS = (
    "a concern module of gcs_tools.client imports of its package only the modules it is built "
    "on (CLIENT_BUILT_ON)"
)
RULE_RELATIVE = "a relative import must resolve inside the project"
RULE_SYNTAX = "every project module must parse"


@dataclass(frozen=True)
class Import:
    """One imported module, resolved to an absolute dotted name."""

    module: str
    line: int
    names: tuple[str, ...] = ()
    """For ``from <third-party module> import a, b``: a and b."""


@dataclass(frozen=True)
class Violation:
    """One import that breaks a rule."""

    path: str
    line: int
    module: str
    rule: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: imports {self.module!r}: breaks rule: {self.rule}"


def module_name(relpath: str) -> tuple[str, bool]:
    """Return (dotted module name, is_package) for a repo-relative path such as a/b/c.py."""
    parts = list(Path(relpath).with_suffix("").parts)
    is_package = parts[-1] == "__init__"
    if is_package:
        parts.pop()
    return ".".join(parts), is_package


def within(module: str, package: str) -> bool:
    """True if ``module`` is ``package`` or one of its submodules."""
    return module == package or module.startswith(package + ".")


def within_any(module: str, packages: tuple[str, ...]) -> bool:
    return any(within(module, p) for p in packages)


def is_project(module: str) -> bool:
    return within_any(module, PROJECT_PACKAGES)


def is_third_party(module: str) -> bool:
    top = module.split(".", 1)[0]
    return top not in sys.stdlib_module_names and top not in PROJECT_PACKAGES


def owning_package(module: str) -> str:
    """The unit a rule talks about: firmware_sim.<sub>, the firmware_sim root, or gcs_tools."""
    parts = module.split(".")
    if parts[0] == "firmware_sim" and len(parts) > 1:
        return ".".join(parts[:2])
    return parts[0]


def resolve_relative(importer: str, is_package: bool, level: int, target: str | None) -> str | None:
    """Absolute name of ``from <level dots><target> import ...`` inside module ``importer``."""
    base = importer.split(".") if is_package else importer.split(".")[:-1]
    if level - 1 > len(base) - 1:
        return None  # climbs above the top-level package
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join([*base, target] if target else base)


def collect_imports(tree: ast.AST, importer: str, is_package: bool) -> list[Import | Violation]:
    """Every module that ``tree`` imports; a relative import that cannot resolve is a Violation."""
    found: list[Import | Violation] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend(Import(alias.name, node.lineno) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = resolve_relative(importer, is_package, node.level, node.module)
                if base is None:
                    dots = "." * node.level + (node.module or "")
                    found.append(Violation("", node.lineno, dots, RULE_RELATIVE))
                    continue
            else:
                base = node.module or ""
            if is_project(base):
                # `from firmware_sim import plant` imports firmware_sim.plant: judge each name.
                found.extend(
                    Import(base if alias.name == "*" else f"{base}.{alias.name}", node.lineno)
                    for alias in node.names
                )
            else:
                names = tuple(alias.name for alias in node.names)
                found.append(Import(base, node.lineno, names))
    return found


def broken_rules(importer: str, imported: str, names: tuple[str, ...] = ()) -> list[str]:
    """The rules that ``importer`` breaks by importing ``imported`` (both absolute names; the
    ``names`` it takes from a third-party module)."""
    rules: list[str] = []
    unit = owning_package(importer)
    target = owning_package(imported)
    project = is_project(imported)
    top = imported.split(".", 1)[0]

    if unit == CORE:
        if project and target != CORE:
            rules.append(RULE_CORE_PROJECT)
        if is_third_party(imported) and top not in CORE_THIRD_PARTY:
            rules.append(RULE_CORE_THIRD_PARTY)
    if unit in LOW_LEVEL and project and target not in (unit, CORE):
        rules.append(RULE_LOW_LEVEL)
    if top == "pymavlink" and unit != MAVLINK and unit != GCS:
        rules.append(RULE_PYMAVLINK)
    if top == "zenoh" and unit not in ZENOH_USERS:
        rules.append(RULE_ZENOH)
    hosting = importer == PLANT_HOST and within(imported, HOSTED_PLANT)
    if unit == AUTOPILOT and target == PLANT and not hosting:
        rules.append(RULE_AUTOPILOT_PLANT)
    if unit == PLANT and target == AUTOPILOT:
        rules.append(RULE_PLANT_AUTOPILOT)
    if unit == GCS and within(imported, "firmware_sim") and target not in GCS_MAY_USE:
        rules.append(RULE_GCS)
    if within(importer, "firmware_sim") and target == GCS and not within(importer, TEST_HARNESS):
        rules.append(RULE_NO_GCS)
    touches_link = any(
        imported == module and (not taken or set(taken) & set(names))
        for module, taken in LINK_IMPORTS
    )
    if within(importer, CLIENT) and importer != CLIENT_LINK and touches_link:
        rules.append(RULE_CLIENT_LINK)
    built_on = CLIENT_BUILT_ON.get(importer)
    if built_on is not None and within(imported, CLIENT):
        sibling = imported.split(".")[2] if imported.count(".") >= 2 else ""
        if sibling not in built_on:
            rules.append(RULE_CLIENT_CONCERNS)
    return rules


def check_source(source: str, relpath: str) -> list[Violation]:
    """All import-direction violations in ``source``, the text of repo-relative ``relpath``."""
    importer, is_package = module_name(relpath)
    try:
        tree = ast.parse(source, filename=relpath)
    except SyntaxError as exc:
        return [Violation(relpath, exc.lineno or 0, "<unparsed>", f"{RULE_SYNTAX}: {exc.msg}")]
    violations: list[Violation] = []
    for item in collect_imports(tree, importer, is_package):
        if isinstance(item, Violation):
            violations.append(Violation(relpath, item.line, item.module, item.rule))
            continue
        violations.extend(
            Violation(relpath, item.line, item.module, rule)
            for rule in broken_rules(importer, item.module, item.names)
        )
    return violations


def project_files() -> list[Path]:
    return sorted(
        path
        for package in PROJECT_PACKAGES
        for path in (REPO_ROOT / package).rglob("*.py")
        if "__pycache__" not in path.parts
    )


def test_project_imports_point_down() -> None:
    files = project_files()
    relpaths = {f.relative_to(REPO_ROOT).as_posix() for f in files}
    expected = {"firmware_sim/__init__.py", "gcs_tools/__init__.py"}
    assert expected <= relpaths, f"scan found {sorted(relpaths)}, expected at least {expected}"
    violations = [
        v
        for f in files
        for v in check_source(f.read_text(encoding="utf-8"), f.relative_to(REPO_ROOT).as_posix())
    ]
    report = "\n".join(str(v) for v in violations)
    assert not violations, f"{len(violations)} import-direction violation(s):\n{report}"


@pytest.mark.parametrize(
    ("relpath", "source", "module", "rule"),
    [
        ("firmware_sim/core/mixer.py", "import zenoh\n", "zenoh", RULE_ZENOH),
        (
            "firmware_sim/core/mixer.py",
            "import scipy.linalg\n",
            "scipy.linalg",
            RULE_CORE_THIRD_PARTY,
        ),
        (
            "firmware_sim/core/mixer.py",
            "from ..parameters import spec\n",
            "firmware_sim.parameters.spec",
            RULE_CORE_PROJECT,
        ),
        (
            "firmware_sim/core/__init__.py",
            "from .. import wire\n",
            "firmware_sim.wire",
            RULE_CORE_PROJECT,
        ),
        (
            "firmware_sim/wire/codec.py",
            "from pymavlink import mavutil\n",
            "pymavlink",
            RULE_PYMAVLINK,
        ),
        (
            "firmware_sim/wire/codec.py",
            "from firmware_sim.parameters import store\n",
            "firmware_sim.parameters.store",
            RULE_LOW_LEVEL,
        ),
        (
            "firmware_sim/mavlink/link.py",
            "from ..wire.keys import state_key\n",
            "firmware_sim.wire.keys.state_key",
            RULE_LOW_LEVEL,
        ),
        ("firmware_sim/mavlink/link.py", "import zenoh\n", "zenoh", RULE_ZENOH),
        (
            "firmware_sim/autopilot/loop.py",
            "from firmware_sim import plant\n",
            "firmware_sim.plant",
            RULE_AUTOPILOT_PLANT,
        ),
        (
            "firmware_sim/autopilot/flight.py",
            "from firmware_sim.plant.hosted import HostedPlant\n",
            "firmware_sim.plant.hosted.HostedPlant",
            RULE_AUTOPILOT_PLANT,
        ),
        (
            "firmware_sim/autopilot/main.py",
            "from firmware_sim.plant.server import WorldServer\n",
            "firmware_sim.plant.server.WorldServer",
            RULE_AUTOPILOT_PLANT,
        ),
        (
            "firmware_sim/plant/main.py",
            "from ..autopilot.clock import Clock\n",
            "firmware_sim.autopilot.clock.Clock",
            RULE_PLANT_AUTOPILOT,
        ),
        (
            "firmware_sim/autopilot/loop.py",
            "from pymavlink import mavutil\n",
            "pymavlink",
            RULE_PYMAVLINK,
        ),
        ("gcs_tools/cli.py", "import zenoh\n", "zenoh", RULE_ZENOH),
        (
            "gcs_tools/cli.py",
            "from firmware_sim.mavlink import link\n",
            "firmware_sim.mavlink.link",
            RULE_GCS,
        ),
        (
            "gcs_tools/tune.py",
            "from firmware_sim.testing import fixtures\n",
            "firmware_sim.testing.fixtures",
            RULE_GCS,
        ),
        ("firmware_sim/autopilot/main.py", "import gcs_tools.cli\n", "gcs_tools.cli", RULE_NO_GCS),
        (
            "gcs_tools/client/mission.py",
            "from pymavlink import mavutil\n",
            "pymavlink",
            RULE_CLIENT_LINK,
        ),
        ("gcs_tools/client/faults.py", "import socket\n", "socket", RULE_CLIENT_LINK),
        (
            "gcs_tools/client/params.py",
            "from gcs_tools.client.mission import MissionPlugin\n",
            "gcs_tools.client.mission.MissionPlugin",
            RULE_CLIENT_CONCERNS,
        ),
        (
            "gcs_tools/client/telemetry.py",
            "from . import action\n",
            "gcs_tools.client.action",
            RULE_CLIENT_CONCERNS,
        ),
        ("firmware_sim/core/mixer.py", "from ... import x\n", "...", RULE_RELATIVE),
    ],
)
def test_checker_reports_forbidden_import(
    relpath: str, source: str, module: str, rule: str
) -> None:
    source = '"""Synthetic module."""\n\nimport math\n' + source
    violations = check_source(source, relpath)
    matching = [v for v in violations if v.module == module and v.rule == rule]
    assert matching, f"checker missed {module!r} ({rule}) in {relpath}; it reported {violations}"
    message = str(matching[0])
    for part in (relpath, ":4:", module, rule):
        assert part in message, f"message {message!r} does not name {part!r}"


def test_checker_accepts_allowed_imports() -> None:
    cases = {
        "firmware_sim/core/smc.py": (
            "import math\nimport numpy as np\nfrom numba import njit\n"
            "from . import dynamics\nfrom .mixer import mix\nimport firmware_sim.core.faults\n"
        ),
        "firmware_sim/wire/codec.py": "import struct\nimport zenoh\nfrom ..core import state\n",
        "firmware_sim/mavlink/link.py": (
            "from pymavlink import mavutil\nfrom ..core import frames\n"
        ),
        "firmware_sim/autopilot/main.py": (
            "import zenoh\nfrom firmware_sim import mavlink, parameters, wire\n"
            "from firmware_sim.plant.hosted import HostedPlant\n"
        ),
        "firmware_sim/plant/main.py": "import zenoh\nfrom ..core import dynamics\n",
        "gcs_tools/cli.py": (
            "from pymavlink import mavutil\nfrom firmware_sim import core, parameters, wire\n"
            "from firmware_sim.parameters.spec import ParamSpec\n"
        ),
        "gcs_tools/client/link.py": "import select\nimport socket\nfrom pymavlink import mavutil\n",
        "gcs_tools/client/action.py": (
            "from pymavlink.dialects.v20 import ardupilotmega\n"
            "from gcs_tools.client.link import Link\nfrom .telemetry import TelemetryPlugin\n"
        ),
        "gcs_tools/client/vehicle.py": (
            "from gcs_tools.client.faults import FaultsPlugin\nfrom .mission import MissionPlugin\n"
        ),
    }
    for relpath, source in cases.items():
        violations = check_source(source, relpath)
        assert not violations, f"{relpath}: allowed imports reported as {violations}"
