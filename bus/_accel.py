"""Compiled (mypyc) builds of the per-frame hot path, used only while they match the sources.

The lockstep chain and a Monte Carlo case spend their time in a few pure-Python modules that run
once or more per minor frame (the bus model, the executive, the plant's integrator and models).
``fswemu accel build`` (run by ``make``) compiles them with mypyc into ``<venv>/fswemu-accel``;
the same code, bit for bit the same results (tests/test_accel.py flies both builds), about 1.6x
faster. Nothing is written into the source tree, so a compiled module can never shadow an edited
source: each package of ``MODULES`` calls :func:`extend_path` from its ``__init__``, which puts
the compiled directory in front of the package's ``__path__`` only when the build is fresh — when
every ``.py`` file of bus/, flight_sw/ and sim_plant/ has the content it had at build time (a
compiled module may inline a constant of a module it imports, so every source counts). A stale
build is ignored, with one line on stderr; ``FSWEMU_PURE=1`` ignores any build.

This module is imported by every process at start-up: the standard library only, and a freshness
check that stats the files and hashes only those whose size or time changed.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import sys
import sysconfig
from pathlib import Path
from typing import Any

# The modules compiled, in dotted form. They must be mypy-clean, must not be monkeypatched or have
# their classes subclassed by interpreted code (mypyc forbids it), and must not find data through
# __file__ (it is the build directory). Measured, not guessed: these are where a Monte Carlo case
# and the lockstep chain spend their time; compiling the lateral task, the aircraft model, the
# telemetry and the process loops as well changed the lockstep figure by nothing measurable.
MODULES: tuple[str, ...] = (
    "bus.model",
    "bus.wire",
    "flight_sw.executive.executive",
    "flight_sw.executive.inputs",
    "flight_sw.executive.timesource",
    "flight_sw.apps.attitude_ref.reference",
    "flight_sw.apps.attitude_ref.task",
    "flight_sw.apps.guidance.predictor",
    "sim_plant.integrator",
    "sim_plant.process",
    "sim_plant.sensors",
    "sim_plant.launch_vehicle.atmosphere",
    "sim_plant.launch_vehicle.model",
)
PACKAGES = ("bus", "flight_sw", "sim_plant")  # whose sources the freshness check covers
GROUP = "fswemu_accel"  # mypyc's shared library: <dir>/fswemu_accel__mypyc.<ext>
MANIFEST = "manifest.json"
REPO = Path(__file__).resolve().parent.parent

_state: dict[str, Any] = {}


def accel_dir() -> Path:
    """Where the build lives: ``FSWEMU_ACCEL_DIR``, or ``fswemu-accel`` in the running environment."""
    env = os.environ.get("FSWEMU_ACCEL_DIR")
    return Path(env) if env else Path(sys.prefix) / "fswemu-accel"


def sources() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py"))


def fingerprint(path: Path) -> dict[str, Any]:
    st = path.stat()
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


def abi() -> str:
    return f"{sys.implementation.cache_tag} {sysconfig.get_config_var('EXT_SUFFIX')}"


def check(root: Path | None = None) -> tuple[bool, str]:
    """(fresh, why): whether the build at ``root`` matches the sources and this interpreter."""
    root = root or accel_dir()
    try:
        manifest = json.loads((root / MANIFEST).read_text())
    except FileNotFoundError:
        return False, "not built"
    except (OSError, ValueError) as exc:
        return False, f"{root / MANIFEST}: unreadable ({exc})"
    if manifest.get("abi") != abi():
        return False, f"built for {manifest.get('abi')}, this interpreter is {abi()}"
    if tuple(manifest.get("modules", ())) != MODULES:
        return False, "built for another module list"
    recorded: dict[str, dict[str, Any]] = manifest.get("sources", {})
    now = sources()
    names = {str(p.relative_to(REPO)) for p in now}
    if names != set(recorded):
        changed = sorted(names ^ set(recorded))
        return False, f"{changed[0]} added or removed since the build"
    for p in now:
        rel = str(p.relative_to(REPO))
        old = recorded[rel]
        st = p.stat()
        if st.st_size == old["size"] and st.st_mtime_ns == old["mtime_ns"]:
            continue
        if st.st_size != old["size"] or hashlib.sha256(p.read_bytes()).hexdigest() != old["sha256"]:
            return False, f"{rel} changed since the build"
    return True, "fresh"


def _load_shared(root: Path) -> None:
    """Load mypyc's shared library, which each module's stub imports by name, into sys.modules.

    Not by adding ``root`` to sys.path: its bus/, flight_sw/ and sim_plant/ have no ``__init__``, so
    they would be found as namespace packages ahead of an editable install's real ones.
    """
    name = f"{GROUP}__mypyc"
    if name in sys.modules:
        return
    lib = root / f"{name}{sysconfig.get_config_var('EXT_SUFFIX')}"
    spec = importlib.util.spec_from_file_location(name, lib)
    if spec is None or spec.loader is None:
        raise ImportError(f"{lib}: not loadable")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)


def active() -> bool:
    """Whether this process uses the compiled modules (decided once, at the first package import)."""
    if "active" not in _state:
        _state["active"] = False
        if os.environ.get("FSWEMU_PURE", "") not in ("", "0"):
            _state["why"] = "FSWEMU_PURE is set"
            return False
        root = accel_dir()
        fresh, why = check(root)
        _state["why"] = why
        if fresh:
            try:
                _load_shared(root)
            except (ImportError, OSError) as exc:  # a damaged build must never stop a run: pure Python
                fresh, why = False, f"{root}: {exc}"
                _state["why"] = why
        if fresh:
            _state["active"] = True
            _state["root"] = root
        elif why != "not built":
            print(
                f"fswemu: compiled modules not used ({why}); `make` or `fswemu accel build` rebuilds them",
                file=sys.stderr,
            )
    return bool(_state["active"])


def extend_path(path: list[str], package: str) -> None:
    """Put the compiled modules of ``package`` in front of its sources (called from its ``__init__``)."""
    if active():
        d = _state["root"] / package.replace(".", "/")
        if d.is_dir():
            path.insert(0, str(d))


def status() -> dict[str, Any]:
    """For run metadata and ``fswemu accel``: which build this process runs, and why."""
    on = active()
    loaded = {m: getattr(sys.modules.get(m), "__file__", None) for m in MODULES}
    return {
        "compiled": on,
        "why": _state.get("why", ""),
        "dir": str(accel_dir()),
        "modules_loaded_compiled": sorted(m for m, f in loaded.items() if f and not f.endswith(".py")),
    }
