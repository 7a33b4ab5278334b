"""``fswemu design lateral``: gain-weighted eigenspace assignment from a MODEL.json, and checks.

MODEL.json: ``A``, ``B``, ``M``, ``N`` (lists of rows); ``eigenvalues`` (a number, or ``[re, im]``
for each member of a complex pair, listed as adjacent conjugates); ``desired_eigenvectors`` (one
column per eigenvalue, rows = states; entries a number, ``[re, im]`` or null for "not weighted");
optional ``reference_elements`` (``[row, column]`` pairs; default: the entries equal to 1) and ``Qg``.
Without MODEL.json: the note's example (sim_plant/aircraft/lateral_note.json).
"""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flight_sw.apps.lateral.analysis import classify, identify_modes, sampled_loop_eigenvalues
from flight_sw.apps.lateral.eigenspace import (
    TABLE1_WEIGHTS,
    Design,
    DesignError,
    EigenProblem,
    cost,
    design_point,
    make_problem,
    sweep,
)

TRUTH_TOPIC = "/plant/aircraft/truth"
NOTE_MODEL = Path(__file__).resolve().parent.parent / "sim_plant" / "aircraft" / "lateral_note.json"
NOTE_GAINS_DIR = Path(__file__).resolve().parent.parent / "gains"  # the scenarios' default gains_dir

# The note's Table 1 (rho_e, rho_g, J_e, J_g) and its three printed gain matrices.
TABLE1 = (
    (1.0, 0.0, 2.0e-17, 32.80),
    (1.0, 0.01, 0.0077, 28.17),
    (1.0, 0.05, 0.1697, 22.69),
    (1.0, 0.1, 0.6168, 16.63),
    (1.0, 0.2, 1.5105, 10.14),
    (1.0, 0.5, 2.6575, 6.152),
    (1.0, 1.0, 3.3091, 5.136),
    (1.0, 10.0, 4.7903, 4.559),
    (0.01, 1.0, 5.0980, 4.545),
    (1e-5, 1.0, 5.1371, 4.545),
)
PAPER_GAINS = {
    0.0: [[-0.3096, -0.8200, -5.1642, -0.6697], [0.0230, 0.1138, -0.6396, 2.1203]],
    0.05: [[-0.3976, -0.1249, -4.489, -0.2706], [0.0830, -1.028, -0.6051, 0.9296]],
    1e5: [[-1.0238, 0.3554, -0.2791, 0.1474], [0.1539, -0.3809, -0.9694, 1.4704]],
}
SAMPLED_RATES = (25.0, 50.0, 100.0, 200.0, 500.0)
SAMPLED_DELAY_S = 675e-6  # the command's delivery after the sample, as on the bus
# The note's desired eigenvalues -0.005, -2.5, -1.5 +/- 1.5j, exactly: zeta = 1/sqrt(2), omega_n = 1.5 sqrt(2) (rounded
# to 0.707 and 2.12, the relative errors came out 0.06 points high on omega_n)
DESIGN_VALUES = {
    "dutch_roll_zeta": math.sqrt(0.5),
    "dutch_roll_wn": 1.5 * math.sqrt(2.0),
    "roll_eigenvalue": -2.5,
    "spiral_eigenvalue": -0.005,
}


def _num(x: Any, where: str) -> complex:
    if isinstance(x, bool):
        raise DesignError(f"{where}: {x!r} is not a number")
    if isinstance(x, int | float):
        return complex(float(x), 0.0)
    if isinstance(x, list) and len(x) == 2 and all(isinstance(v, int | float) and not isinstance(v, bool) for v in x):
        return complex(float(x[0]), float(x[1]))
    raise DesignError(f"{where}: {x!r} is not a number or [re, im]")


def load_model(path: Path | None) -> tuple[EigenProblem, dict[str, Any], Path]:
    p = path or NOTE_MODEL
    try:
        raw = json.loads(p.read_text())
    except FileNotFoundError:
        raise DesignError(f"{p}: model file not found") from None
    except json.JSONDecodeError as exc:
        raise DesignError(f"{p}: not valid JSON: {exc}") from None
    if not isinstance(raw, dict):
        raise DesignError(f"{p}: a model file is a JSON object")
    for key in ("A", "B", "M", "N", "eigenvalues", "desired_eigenvectors"):
        if key not in raw:
            raise DesignError(f"{p}: missing key {key!r}")
    evs = [_num(e, f"{p}: eigenvalues[{i}]") for i, e in enumerate(raw["eigenvalues"])]
    rows = raw["desired_eigenvectors"]
    if not isinstance(rows, list) or not all(isinstance(r, list) for r in rows):
        raise DesignError(f"{p}: desired_eigenvectors must be a list of rows (one row per state)")
    vd = np.array(
        [
            [np.nan if v is None else _num(v, f"{p}: desired_eigenvectors[{i}][{j}]") for j, v in enumerate(r)]
            for i, r in enumerate(rows)
        ],
        dtype=complex,
    )
    ref = raw.get("reference_elements")
    if ref is not None and (not isinstance(ref, list) or not all(isinstance(x, list) and len(x) == 2 for x in ref)):
        raise DesignError(f"{p}: reference_elements must be a list of [row, column] pairs")
    try:
        prob = make_problem(
            raw["A"],
            raw["B"],
            raw["M"],
            raw["N"],
            evs,
            vd,
            reference=[tuple(x) for x in ref] if ref is not None else None,
            Q_g=raw.get("Qg"),
        )
    except DesignError as exc:
        raise DesignError(f"{p}: {exc}") from None
    return prob, raw, p


# A design whose cost a Newton step would still lower by more than this (relative) is not the minimum. Converged
# designs of the note's example sit at 1e-17 and below; BFGS stalled by an ill-conditioned cost (rho_r/rho_e of
# 1e11 and more) leaves 0.07 to 1.
SHORTFALL_TOL = 1e-6


def search_shortfall(prob: EigenProblem, d: Design) -> float:
    """How much of the composite cost J is still there to gain at the design, relative: the Newton decrement
    g^T H^-1 g / 2J over the Hessian's positive directions (H by central differences of the analytic gradient).

    The optimiser's own verdict is not exposed by ``design_point``, and its gradient test cannot tell the two
    cases apart: a converged design on a stiff cost has a large gradient along the stiff (reference) directions,
    where the cost is already at its floor, while a stalled one still has far to go along the soft ones.
    """
    if d.rho_g == 0 or d.method == "direct":
        return 0.0  # the closed-form least-squares solution
    # Scaling every weight by one factor changes nothing but the cost's size: evaluate it at order 1, so that
    # weights of 1e300 do not overflow it.
    k = max(d.rho_e, d.rho_g)
    rho = (d.rho_e / k, d.rho_g / k, d.rho_r / k)
    w = d.W.flatten(order="F")
    J, g = cost(prob, w, *rho)
    if not (J > 0 and math.isfinite(J)):
        return 0.0 if J == 0 else math.inf
    n = len(w)
    H = np.zeros((n, n))
    for i in range(n):
        step = np.zeros(n)
        step[i] = 1e-6 * max(1.0, abs(float(w[i])))
        H[:, i] = (cost(prob, w + step, *rho)[1] - cost(prob, w - step, *rho)[1]) / (2.0 * step[i])
    lam, U = np.linalg.eigh(0.5 * (H + H.T))
    gq = U.T @ g
    pos = lam > 0
    dec = float(0.5 * np.sum(gq[pos] ** 2 / lam[pos]) / J)
    return dec if math.isfinite(dec) else math.inf


def _shortfall_text(d: Design, shortfall: float) -> str:
    ratio = d.rho_r / max(d.rho_e, d.rho_g)
    why = (
        f" (rho_r / max(rho_e, rho_g) = {ratio:.3g} makes the cost too stiff for the search: bring --rho-r nearer "
        "100 * max(rho_e, rho_g))"
        if ratio > 1e9
        else ""
    )
    return (
        f"the search stopped short of the minimum for rho_e {d.rho_e:g}, rho_g {d.rho_g:g}, rho_r {d.rho_r:g}: "
        f"a Newton step would still lower the cost by {100 * shortfall:.3g} % of it{why}; J_e, J_g and G are not "
        "that design's"
    )


def design_json(d: Design, shortfall: float = 0.0) -> dict[str, Any]:
    return {
        "G": d.G.tolist(),
        "J_e": d.J_e,
        "J_g": d.J_g,
        "closed_loop_eigenvalues": [[float(e.real), float(e.imag)] for e in _sorted(d.closed_loop_eigenvalues)],
        "rho_e": d.rho_e,
        "rho_g": d.rho_g,
        "rho_r": d.rho_r,
        "rms_gain": d.rms_gain,
        "method": d.method,
        "assigned_eigenvalues": d.assigned,
        "converged": shortfall <= SHORTFALL_TOL,
        "cost_shortfall": shortfall if math.isfinite(shortfall) else None,  # JSON has no Infinity
    }


def _sorted(eigs: np.ndarray) -> list[complex]:
    return sorted((complex(e) for e in eigs), key=lambda e: (round(e.real, 9), e.imag))


def gains_file(d: Design, model_path: Path, prob: EigenProblem) -> dict[str, Any]:
    ratio = d.rho_g / d.rho_e if d.rho_e else math.inf
    digest = hashlib.sha256(model_path.read_bytes()).hexdigest()
    return {
        "label": f"rho_g/rho_e = {ratio:g} (gain-weighted eigenspace assignment)",
        "source": f"fswemu design lateral {model_path.name} (sha256 {digest[:16]})",
        "rho_e": d.rho_e,
        "rho_g": d.rho_g,
        "rho_r": d.rho_r,
        "J_e": d.J_e,
        "J_g": d.J_g,
        "measurements": ["p", "r", "a_y", "beta_dot"],
        "controls": ["a_roll", "a_yaw"],
        "G": [[round(float(v), 12) for v in row] for row in d.G],
        "N": prob.N.tolist(),
        "design_eigenvalues": [[e.real, e.imag] for e in prob.eigenvalues],
    }


def table1_text(designs: tuple[Design, ...], *, note: bool = True) -> str:
    """The sweep as the note's Table 1; ``note``: the note's aircraft, so its printed values stand beside ours
    (for another model they would compare two different aircraft)."""
    if not note:
        lines = [
            "designs over rho_g/rho_e",
            f"{'rho_e':>8} {'rho_g':>6} {'rho_g/rho_e':>11} | {'J_e':>10} | {'J_g':>8} | "
            f"{'rms gain':>8} {'found by':>10}",
        ]
        for d in designs:
            lines.append(
                f"{d.rho_e:8g} {d.rho_g:6g} {d.rho_g / d.rho_e:11g} | {d.J_e:10.4g} | {d.J_g:8.4g} | "
                f"{d.rms_gain:8.4f} {d.method:>10}"
            )
        return "\n".join(lines)
    lines = [
        "Table 1: designs over rho_g/rho_e (ours next to the note's)",
        f"{'rho_e':>8} {'rho_g':>6} {'rho_g/rho_e':>11} | {'J_e':>10} {'J_e note':>10} | {'J_g':>8} "
        f"{'J_g note':>8} | {'rms gain':>8} {'found by':>10}",
    ]
    paper = {(r[0], r[1]): r for r in TABLE1}
    for d in designs:
        pr = paper.get((d.rho_e, d.rho_g))
        ratio = d.rho_g / d.rho_e
        pe = f"{pr[2]:10.4g}" if pr else " " * 10
        pg = f"{pr[3]:8.4g}" if pr else " " * 8
        lines.append(
            f"{d.rho_e:8g} {d.rho_g:6g} {ratio:11g} | {d.J_e:10.4g} {pe} | {d.J_g:8.4g} {pg} | "
            f"{d.rms_gain:8.4f} {d.method:>10}"
        )
    return "\n".join(lines)


def plot_fig1(designs: tuple[Design, ...], path: Path, *, note: bool = True) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=120)
    je = [d.J_e for d in designs]
    jg = [d.J_g for d in designs]
    ax.plot(je, jg, "o-", label="fswemu")
    if note:  # the note's points belong to the note's aircraft only
        ax.plot([r[2] for r in TABLE1], [r[3] for r in TABLE1], "x", ms=9, label="note, Table 1")
    for d in designs:
        ax.annotate(f"{d.rho_g / d.rho_e:g}", (d.J_e, d.J_g), textcoords="offset points", xytext=(6, 4), fontsize=8)
    ax.set_xlabel("eigenvector error $J_e$")
    ax.set_ylabel("gain magnitude $J_g$")
    ax.set_title("Fig. 1: $J_g$ vs $J_e$ as a function of $\\rho_g/\\rho_e$")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def sampled_table(prob: EigenProblem, d: Design, rates: tuple[float, ...], delay_s: float) -> list[dict[str, Any]]:
    rows = []
    for rate in rates:
        row: dict[str, Any] = {"rate_hz": rate}
        for ft in ("delay", "solve"):
            eigs = sampled_loop_eigenvalues(prob.A, prob.B, prob.M, prob.N, d.G, rate, delay_s, ft)
            modes = classify(eigs)
            row[ft] = {
                "eigenvalues": [[round(e.real, 6), round(e.imag, 6)] for e in _sorted(eigs)],
                "dutch_roll_zeta": modes.dutch_roll_zeta,
                "dutch_roll_wn": modes.dutch_roll_wn,
            }
        rows.append(row)
    return rows


def identify_run(mcap: Path) -> dict[str, Any]:
    """The closed loop's modes from a run's /plant/aircraft/truth, after the last pilot input."""
    from tools.runlog.reader import NotMcapError, iter_messages, log_error_text, read_run_summary

    try:
        summ = read_run_summary(mcap)
        if not summ.topics.get(TRUTH_TOPIC):
            raise DesignError(
                f"{mcap}: not a lateral run log: no {TRUTH_TOPIC} messages (the aircraft's truth, which --identify "
                "fits)"
            )
        recs = [json.loads(d) for _t, _l, d in iter_messages(mcap, [TRUTH_TOPIC])]
    except DesignError:
        raise
    except NotMcapError as exc:  # not MCAP at all, or a file with no record in it
        raise DesignError(f"{log_error_text(mcap, exc)}: not a fswemu run log") from None
    except IsADirectoryError:
        raise DesignError(f"{mcap}: is a directory, not a run log (give DIR/run.mcap)") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DesignError(log_error_text(mcap, exc)) from None
    if len(recs) < 50:
        raise DesignError(f"{mcap}: {TRUTH_TOPIC} has {len(recs)} samples; a lateral run is needed")
    try:
        last_input = max((r["t_ns"] for r in recs if any(abs(v) > 0 for v in r["u_pilot"])), default=None)
        if last_input is None:
            # Without an input the "free response" is the sensor noise fed back (or nothing at all): the fit
            # would print modes that are not the aircraft's.
            raise DesignError(
                f"{mcap}: no pilot input in the run: nothing excited the modes (fly [[aircraft.pilot]] doublets "
                "and a roll pulse, as scenarios/lateral.toml does)"
            )
        free = [r for r in recs if r["t_ns"] > last_input]
        if len(free) < 100:
            raise DesignError(
                f"{mcap}: only {len(free)} samples after the last pilot input: fly longer after the doublet"
            )
        t = np.array([r["t_ns"] for r in free], dtype=float) * 1e-9
        x = np.array([[r["beta"], r["p"], r["r"], r["phi"]] for r in free], dtype=float)
        u = np.array([r["u"] for r in free], dtype=float)
    except DesignError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise DesignError(
            f"{mcap}: {TRUTH_TOPIC} is not the aircraft's truth record ({type(exc).__name__}: {exc})"
        ) from None
    try:
        with np.errstate(all="ignore"):  # a degenerate response's log(0) is reported below, not warned about
            modes = identify_modes(t, x, u)
    except (ValueError, np.linalg.LinAlgError) as exc:  # e.g. a response the fit finds no dutch roll pair in
        raise DesignError(f"{mcap}: the modes cannot be identified from the free response: {exc}") from None
    roll = -1.0 / modes.roll_time_constant_s
    spiral = -1.0 / modes.spiral_time_constant_s
    ident = {
        "dutch_roll_zeta": modes.dutch_roll_zeta,
        "dutch_roll_wn": modes.dutch_roll_wn,
        "roll_eigenvalue": roll,
        "spiral_eigenvalue": spiral,
        "roll_time_constant_s": modes.roll_time_constant_s,
        "spiral_time_constant_s": modes.spiral_time_constant_s,
    }
    design, design_source = _flown_design(mcap)
    # of the magnitude: + is a faster (roll, spiral) or better damped mode, whatever the eigenvalue's sign
    err = {k: (abs(ident[k]) - abs(v)) / abs(v) for k, v in design.items()}
    # The errors are of magnitudes: an unstable mode would read as a "faster" one; say so instead.
    unstable = [
        name
        for name, bad in (
            ("dutch_roll", modes.dutch_roll_zeta < 0),
            ("roll", roll >= 0),
            ("spiral", spiral >= 0),
        )
        if bad
    ]
    return {
        "run": str(mcap),
        "samples": len(free),
        "from_t_s": float(t[0]),
        "participation_pct": modes.participation_pct,
        "identified": ident,
        "design": design,
        "design_source": design_source,
        "relative_error": err,
        "unstable_modes": unstable,
        "eigenvalues": [[e.real, e.imag] for e in _sorted(modes.eigenvalues)],
    }


def _flown_design(mcap: Path) -> tuple[dict[str, float], str]:
    """The design values to compare with: those of the gains file the run flew (attached to its log as it
    started), else the note's. A run that flew its own design would otherwise be judged against the note's."""
    from tools.runlog.reader import read_early_attachment

    try:
        raw = read_early_attachment(mcap, "lateral_law.gains.json")
        evs = json.loads(raw)["design_eigenvalues"] if raw is not None else None
        modes = classify(np.array([complex(float(a), float(b)) for a, b in evs])) if evs else None
    except (OSError, ValueError, KeyError, TypeError):
        modes = None  # an older log, a gains file without design eigenvalues (e.g. the note's printed G)
    if modes is None:
        return dict(DESIGN_VALUES), "the note's design (the run's gains file gives no design_eigenvalues)"
    return {
        "dutch_roll_zeta": modes.dutch_roll_zeta,
        "dutch_roll_wn": modes.dutch_roll_wn,
        "roll_eigenvalue": -1.0 / modes.roll_time_constant_s,
        "spiral_eigenvalue": -1.0 / modes.spiral_time_constant_s,
    }, "design_eigenvalues of the gains file the run started with (attachment lateral_law.gains.json)"


# What ``direct`` says when the weighted elements do not fix W; its advice (rho_g > 0) cannot help, since the
# gain-weighted search starts from that same direct solution (flight_sw/apps/lateral/eigenspace.py).
_DIRECT_SINGULAR = "A_D^T Q_d A_D is singular"


def _design_error_text(exc: DesignError, prob: EigenProblem, rho_g: float | None, do_sweep: bool) -> str:
    text = str(exc)
    if not text.startswith(_DIRECT_SINGULAR):
        return text
    big = max(abs(complex(e)) for e in prob.eigenvalues)
    scale = float(np.max(np.abs(np.linalg.eigvals(prob.A)))) or 1.0
    if big > 1e4 * scale:
        why = (
            f"the desired eigenvalues reach |lambda| = {big:.3g} against {scale:.3g} for A's, which leaves A_D "
            "numerically rank deficient (bring them nearer the plant's scale)"
        )
    else:
        why = "the weighted eigenvector elements do not fix W (weight more elements)"
    if do_sweep:
        start = "; the sweep starts from this direct solution, so it cannot run either"
    elif rho_g:
        start = f"; rho_g = {rho_g:g} does not avoid it: the gain-weighted search starts from this direct solution"
    else:
        start = "; rho_g > 0 would not avoid it: the gain-weighted search starts from this same solution"
    return f"{_DIRECT_SINGULAR}: {why}{start}"


def plot_formats() -> dict[str, str]:
    """The file types --plot can write (matplotlib's Agg canvas), by extension."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    return dict(FigureCanvasAgg.get_supported_filetypes())


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
        return a.resolve() == b.resolve()
    except OSError:
        return False


def _existing_file_text(p: Path) -> str:
    """What an existing --out target is, for the refusal: a gains file (and whether a scenario flies it) or not."""
    if not p.is_file():  # a device (/dev/full would read forever), a FIFO, a dangling link
        return "exists and is not a regular file"
    try:
        with p.open("rb") as f:
            doc = json.loads(f.read(1 << 20))  # a gains file is under 2 kB; no need to read a big file through
    except (OSError, UnicodeDecodeError, ValueError):
        doc = None
    if not (isinstance(doc, dict) and "G" in doc):
        return "exists and is not a gains file"
    flown = " the scenarios fly (lateral_law.design)" if _same_file(p.parent, NOTE_GAINS_DIR) else ""
    return f"exists: a gains file{flown}, label {doc.get('label')!r}"


def check_output(flag: str, value: str, inputs: Sequence[tuple[str, Path]], *, replace: bool = True) -> Path:
    """An output path that can be written, and is none of the inputs: checked before any design is computed.

    ``replace`` False (--out): an existing file is refused too. A gains file is what a scenario flies, and the
    designer who replaces one by mistake cannot tell from the new file what the old one held.
    """
    p = Path(value)
    if p.is_dir():
        raise DesignError(f"{flag} {value}: is a directory (give a file name)")
    for what, src in inputs:
        if _same_file(p, src):
            raise DesignError(f"{flag} {value}: is the {what} {src}: it would be overwritten; choose another file")
    if not replace and (p.exists() or p.is_symlink()):
        raise DesignError(
            f"{flag} {value}: {_existing_file_text(p)}; it would be overwritten (remove it first, or choose "
            "another name)"
        )
    anc = p.absolute().parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise DesignError(f"{flag} {value}: {anc} is a file, not a directory: cannot create the folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise DesignError(f"{flag} {value}: cannot write under {anc} (permission denied)")
    return p


def write_new_file(path: Path, text: str, flag: str) -> None:
    """Write ``path``, which must not exist, whole or not at all.

    Written beside it and linked into place: a write that fails (disk full, a read-only mount) leaves no
    truncated gains file, and a file that appeared since the check is not replaced.
    """
    tmp: Path | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        tmp = Path(name)
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide the gains file from other users
        try:
            os.link(tmp, path)
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP) or path.exists():
                raise
            os.replace(tmp, path)  # a file system without hard links (FAT, some network mounts)
    except FileExistsError:
        raise DesignError(f"{flag} {path}: appeared while the design ran; not overwritten") from None
    except OSError as exc:
        raise DesignError(f"{flag} {path}: cannot write it: {exc.strerror or exc}") from None
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)


def _check_plot(value: str, inputs: Sequence[tuple[str, Path]]) -> Path:
    ext = Path(value).suffix.lower().lstrip(".")
    fmts = plot_formats()
    if ext not in fmts:
        got = f"'.{ext}'" if ext else "no extension"
        raise DesignError(
            f"--plot {value}: {got}; the figure's format is its extension, one of {', '.join(sorted(fmts))}"
        )
    return check_output("--plot", value, inputs)


def _check_flags(
    model: str | None,
    rho_e: float | None,
    rho_g: float | None,
    rho_r: float | None,
    do_sweep: bool,
    plot: str | None,
    out: str | None,
    identify: str | None,
    sampled: bool,
) -> None:
    """Combinations that could not all be honoured are refused, in one line, before anything is computed."""
    weights = [f for f, v in (("--rho-e", rho_e), ("--rho-g", rho_g), ("--rho-r", rho_r)) if v is not None]
    if identify:
        other = [*(["MODEL"] if model else []), *weights, *(["--sweep"] if do_sweep else [])]
        other += [f for f, v in (("--plot", plot), ("--out", out), ("--sampled", sampled)) if v]
        if other:
            raise DesignError(
                f"--identify reads the modes of a run and designs nothing: {', '.join(other)} cannot go with it "
                "(run the design separately)"
            )
        return
    if do_sweep and weights:
        raise DesignError(
            f"--sweep flies the note's ten weightings: {', '.join(weights)} would be ignored "
            "(give the weights without --sweep for one design)"
        )
    if do_sweep and out:
        raise DesignError("--out writes one gains file: give --rho-e/--rho-g instead of --sweep")
    if out and plot and _same_file(Path(out), Path(plot)):
        raise DesignError(f"--out {out} and --plot {plot} are the same file")


def main_design_lateral(
    model: str | None,
    rho_e: float | None,
    rho_g: float | None,
    rho_r: float | None,
    do_sweep: bool,
    as_json: bool,
    plot: str | None,
    out: str | None,
    identify: str | None,
    sampled: bool,
) -> int:
    try:
        _check_flags(model, rho_e, rho_g, rho_r, do_sweep, plot, out, identify, sampled)
        if identify:
            res = identify_run(Path(identify))
            if as_json:
                print(json.dumps(res, indent=2))
            else:
                _print_identified(identify, res)
            return 0
        model_file = Path(model) if model else NOTE_MODEL
        inputs = [("model file", model_file)]
        out_path = check_output("--out", out, inputs, replace=False) if out else None
        plot_path = _check_plot(plot, inputs) if plot else None
        prob, _raw, model_path = load_model(Path(model) if model else None)
        note = model_path.resolve() == NOTE_MODEL
        if prob.l < prob.n and not as_json:
            print(
                f"note: {prob.l} measurements for {prob.n} states: only {prob.l} eigenvalues are assigned; "
                f"the other {prob.n - prob.l} are where the gains put them (check their stability)"
            )
        doc: dict[str, Any] = {}
        try:
            if do_sweep:
                sw = sweep(prob)
                designs = sw.designs
                chosen = sw.designs[0]
                short = [search_shortfall(prob, d) for d in sw.designs]
                if as_json:
                    doc["designs"] = [design_json(d, f) for d, f in zip(sw.designs, short, strict=True)]
                else:
                    print(table1_text(sw.designs, note=note))
                    for line in sw.report:
                        print(f"search: {line}")
                    if note:
                        _gain_comparison(sw.designs)
            else:
                re_ = 1.0 if rho_e is None else rho_e
                rg = 0.0 if rho_g is None else rho_g
                chosen = design_point(prob, re_, rg, rho_r)
                short = [search_shortfall(prob, chosen)]
                if as_json:
                    doc["design"] = design_json(chosen, short[0])
                else:
                    _print_design(chosen)
                designs = sweep(prob).designs if plot_path else (chosen,)
        except DesignError as exc:
            raise DesignError(_design_error_text(exc, prob, rho_g, do_sweep)) from None
        for d, f in zip(designs if do_sweep else (chosen,), short, strict=True):
            if f > SHORTFALL_TOL:  # on stderr: --json's document stays one document, with "converged": false
                print(f"fswemu design lateral: warning: {_shortfall_text(d, f)}", file=sys.stderr)
        if plot_path:
            plot_fig1(designs, plot_path, note=note)
        if sampled:
            rows = sampled_table(prob, chosen, SAMPLED_RATES, SAMPLED_DELAY_S)
            ratio = chosen.rho_g / chosen.rho_e if chosen.rho_e else math.inf
            which = f"the rho_g/rho_e = {ratio:g} design (rho_e {chosen.rho_e:g}, rho_g {chosen.rho_g:g})"
            if as_json:
                doc["sampled"] = {
                    "rho_e": chosen.rho_e,
                    "rho_g": chosen.rho_g,
                    "rho_r": chosen.rho_r,
                    "delay_s": SAMPLED_DELAY_S,
                    "rows": rows,
                }
            else:
                if do_sweep:
                    which += ", the sweep's first"
                print(
                    f"sampled loop of {which} (command delivered {SAMPLED_DELAY_S * 1e6:.0f} µs after the sample, "
                    "held): dominant eigenvalues"
                )
                for r in rows:
                    for ft in ("delay", "solve"):
                        ev = ", ".join(f"{a:+.4f}{b:+.4f}j" for a, b in r[ft]["eigenvalues"])
                        print(f"  {r['rate_hz']:6g} Hz {ft:5s}: {ev}")
        if as_json:
            # one JSON document; without --sampled it is what it always was (the list, or the one design)
            if not sampled:
                print(json.dumps(doc["designs"] if do_sweep else doc["design"], indent=2))
            else:
                print(json.dumps(doc, indent=2))
        if out_path and short[0] > SHORTFALL_TOL:
            raise DesignError(f"--out {out_path}: not written: {_shortfall_text(chosen, short[0])}")
        if out_path:
            write_new_file(out_path, json.dumps(gains_file(chosen, model_path, prob), indent=2) + "\n", "--out")
            if not as_json:
                print(f"wrote {out_path}")
        return 0
    except DesignError as exc:
        print(f"fswemu design lateral: {exc}", file=sys.stderr)
        return 2


def _print_identified(identify: str, res: dict[str, Any]) -> None:
    i, e, d = res["identified"], res["relative_error"], res["design"]
    print(
        f"{identify}: closed-loop modes identified from {res['samples']} truth samples "
        f"after t = {res['from_t_s']:.2f} s"
    )
    print(
        f"  dutch roll: zeta {i['dutch_roll_zeta']:.4f} "
        f"(design {d['dutch_roll_zeta']:.5g}, {100 * e['dutch_roll_zeta']:+.2f} %), "
        f"omega_n {i['dutch_roll_wn']:.4f} rad/s (design {d['dutch_roll_wn']:.5g}, {100 * e['dutch_roll_wn']:+.2f} %)"
    )
    print(
        f"  roll: {i['roll_eigenvalue']:.4f} 1/s, time constant {i['roll_time_constant_s']:.3f} s "
        f"(design {d['roll_eigenvalue']:.5g}, {100 * e['roll_eigenvalue']:+.2f} %)"
    )
    print(
        f"  spiral: {i['spiral_eigenvalue']:.5f} 1/s, time constant {i['spiral_time_constant_s']:.1f} s "
        f"(design {d['spiral_eigenvalue']:.5g}, {100 * e['spiral_eigenvalue']:+.2f} %)"
    )
    print(f"  design values: {res['design_source']}")
    part = res["participation_pct"] or {}
    print("  share of the free response: " + ", ".join(f"{k} {v:.1f} %" for k, v in part.items()))
    if res["unstable_modes"]:
        print(
            f"  warning: {', '.join(res['unstable_modes'])} identified unstable (eigenvalue in the right half-plane): "
            "its % is of the magnitude and does not mean faster; the closed loop, or the fit, is not the design's"
        )
    weak = [k for k, v in part.items() if v < 1.0]
    if weak:
        print(
            f"  warning: {', '.join(weak)} hardly excited in this window: that estimate is not reliable "
            "(excite it: e.g. a roll pulse for the spiral, then a long free flight)"
        )


def _print_design(d: Design) -> None:
    print(f"rho_e {d.rho_e:g}  rho_g {d.rho_g:g}  rho_r {d.rho_r:g}   ({d.method}, {d.iterations} iterations)")
    print(f"J_e = {d.J_e:.6g}   J_g = {d.J_g:.6g}   rms gain = {d.rms_gain:.4f}")
    print("G =")
    for row in d.G:
        print("   [" + "  ".join(f"{v:9.4f}" for v in row) + "]")
    ev = ", ".join(f"{e.real:+.6g}{e.imag:+.6g}j" for e in _sorted(d.closed_loop_eigenvalues))
    print(f"closed-loop eigenvalues: {ev}")


def _gain_comparison(designs: tuple[Design, ...]) -> None:
    for d in designs:
        ratio = d.rho_g / d.rho_e
        for key, paper in PAPER_GAINS.items():
            if math.isclose(ratio, key, rel_tol=1e-9, abs_tol=1e-12):
                diff = float(np.max(np.abs(d.G - np.array(paper))))
                print(f"G for rho_g/rho_e = {key:g}: largest difference from the note's printed matrix {diff:.1e}")


__all__ = ["TABLE1_WEIGHTS", "load_model", "main_design_lateral"]
