"""``fswemu accel``: build, check or remove the compiled (mypyc) hot-path modules (bus/_accel.py).

``make run`` and ``make test`` call ``fswemu accel build --if-stale``; without a C compiler the
build is skipped and everything runs as pure Python, the same results, a Monte Carlo case
about 1.5-1.65x and a lockstep run 1.1-1.3x slower.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

from bus import _accel

# Run in a child process (cwd = the repository, so that mypy resolves the module names and reads
# the project's [tool.mypy]): mypyc type-checks and generates C, setuptools compiles it.
_BUILD = """
import sys
from mypyc.build import mypycify
from setuptools import setup
from bus._accel import GROUP, MODULES
out, tmp = sys.argv[1], sys.argv[2]
ext = mypycify([m.replace(".", "/") + ".py" for m in MODULES], opt_level="3", multi_file=True,
               target_dir=tmp + "/c", group_name=GROUP)
setup(name="fswemu-accel", ext_modules=ext,
      script_args=["build_ext", "--build-lib", out, "--build-temp", tmp + "/o", "--parallel", "2"])
"""


class AccelError(RuntimeError):
    pass


def compiler() -> str | None:
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    return shutil.which(cc)


def build(root: Path, *, verbose: bool = False) -> float:
    """Compile MODULES into ``root`` (replacing what is there); returns the seconds it took."""
    if compiler() is None:
        raise AccelError(f"no C compiler ({sysconfig.get_config_var('CC')!r}) on PATH: install gcc, or run pure Python")
    t0 = time.perf_counter()
    # Fingerprint first: a source edited while the build runs makes the new build stale, not wrong.
    fps = {str(p.relative_to(_accel.REPO)): _accel.fingerprint(p) for p in _accel.sources()}
    root.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="fswemu-accel-") as tmp:
        new = Path(tmp) / "out"
        env = dict(os.environ, FSWEMU_PURE="1")  # the build imports bus/: never from an old build
        proc = subprocess.run(
            [sys.executable, "-c", _BUILD, str(new), tmp],
            cwd=_accel.REPO,
            env=env,
            capture_output=not verbose,
            text=True,
        )
        if proc.returncode != 0:
            tail = "\n".join(((proc.stdout or "") + (proc.stderr or "")).strip().splitlines()[-15:])
            raise AccelError(f"mypyc build failed (exit {proc.returncode}):\n{tail}")
        manifest = {
            "abi": _accel.abi(),
            "modules": list(_accel.MODULES),
            "built": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "python": sys.version,
            "sources": fps,
        }
        (new / _accel.MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
        old = root.with_name(root.name + ".old")
        shutil.rmtree(old, ignore_errors=True)
        if root.exists():
            root.rename(old)
        shutil.move(str(new), root)
        shutil.rmtree(old, ignore_errors=True)
    return time.perf_counter() - t0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "accel",
        help="build, check or remove the compiled hot-path modules (mypyc)",
        description=(
            "The per-frame hot path (bus model, executive, plant integrator and models; the list is "
            "bus/_accel.py MODULES) can run compiled by mypyc: the same code and bit-identical results, "
            "a Monte Carlo case about 1.5-1.65x faster, a lockstep run 1.1-1.3x. The build goes to "
            "<venv>/fswemu-accel and is used only while every source "
            "of bus/, flight_sw/ and sim_plant/ is unchanged since it was made; FSWEMU_PURE=1 ignores it."
        ),
    )
    p.add_argument("action", nargs="?", choices=["status", "build", "clean"], default="status")
    p.add_argument("--if-stale", action="store_true", help="build: only when the build is missing or stale")
    p.add_argument("--verbose", action="store_true", help="build: show mypyc's and the compiler's output")
    p.add_argument("--json", action="store_true", help="status: as JSON")
    p.set_defaults(fn=_cmd_accel)


def _cmd_accel(args: argparse.Namespace) -> int:
    root = _accel.accel_dir()
    if args.action == "clean":
        shutil.rmtree(root, ignore_errors=True)
        print(f"removed {root}")
        return 0
    fresh, why = _accel.check(root)
    if args.action == "build":
        if args.if_stale and fresh:
            return 0
        print(f"fswemu accel: compiling {len(_accel.MODULES)} modules with mypyc into {root} ({why}) ...", flush=True)
        try:
            secs = build(root, verbose=args.verbose)
        except AccelError as exc:
            print(f"fswemu accel: {exc}", file=sys.stderr)
            return 3
        print(f"fswemu accel: built in {secs:.0f} s")
        return 0
    st = _accel.status()
    st.update({"fresh": fresh, "build": why, "modules": list(_accel.MODULES), "compiler": compiler()})
    if args.json:
        print(json.dumps(st, indent=1))
        return 0
    state = "in use" if st["compiled"] else f"not in use ({st['why']})"
    print(f"compiled modules: {state}")
    print(f"  build: {root} — {why}")
    print(f"  C compiler: {st['compiler'] or 'none found'}")
    for m in _accel.MODULES:
        print(f"  {m}")
    return 0
