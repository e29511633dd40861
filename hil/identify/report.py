"""`hil identify --report DIR`: what the fit determined, how well, and what the record could not say.

DIR/report.md: the parameter table (BASE, fitted, 95 % interval, relative sigma, notes), the combinations
the data determines, the poorly determined parameters with what would excite them, the strong
correlations, the held-out validation (NRMSE of the fitted and of BASE's numbers); DIR/validation.png
(measured against simulated speeds on the held-out part), DIR/residuals.png (the fit's residuals over
time and their distribution against the encoders' quantisation), DIR/coil.png (the coil current).
"""

from __future__ import annotations

import math
import os

import numpy as np

from hil.identify.pipeline import Identification

POOR = 0.05  # relative sigma above which a parameter is reported as poorly determined
STRONG = 0.9  # |correlation| reported


def _g(v: float, d: int = 5) -> str:
    return "-" if not math.isfinite(v) else f"{v:.{d}g}"


def parameter_rows(ident: Identification) -> list[str]:
    lines = ["| key | symbol | unit | BASE | fitted | 95 % interval | rel. sigma | note |",
             "|---|---|---|---|---|---|---|---|"]
    for v in ident.values:
        iv = f"[{_g(v.lo)}, {_g(v.hi)}]" if v.identified else "-"
        rs = f"{100 * v.rel_sigma:.2g} %" if math.isfinite(v.rel_sigma) else "-"
        note = v.note or ("" if v.identified else "held")
        lines.append(f"| {v.dotted()} | {v.label} | {v.unit} | {_g(v.base)} | {_g(v.value)} | {iv} | {rs} | {note} |")
    return lines


def correlations(ident: Identification) -> list[tuple[str, str, float]]:
    res = ident.fit
    names = [res.thetas[j].name for j in res.free]
    out = []
    C = res.corr
    for i in range(len(names)):
        for k in range(i + 1, len(names)):
            if abs(C[i, k]) >= STRONG:
                out.append((names[i], names[k], float(C[i, k])))
    return out


STRUCTURE = (
    "The inertias: the mass matrix M = [[J_m + a^2 J_o, a b J_o], [a b J_o, J_f + b^2 J_o]] is one-to-one "
    "with (J_m, J_f, J_o) and the measured torque fixes its scale, so all three are determined (J_m as a "
    "difference M11 - (a/b) M12: its relative error is the largest of the three).",
    "Viscous friction: with two speeds every viscous damper (b_m w_m, b_f w_f, b_o w_o, a viscous clutch "
    "term c s) enters one symmetric 2 x 2 damping matrix: three numbers. The three b are fitted; the clutch's "
    "zero-current coupling c(0) (viscous clutch) or post-yield viscosity c_v (MR clutch) is held at BASE, "
    "and an error in it shows up in the b, not in the model's behaviour.",
    "Coulomb friction per shaft, the MR yield T_y(0) and a friction plate's capacity are separable: their "
    "sign functions act on different speeds (w_m, w_f, w_o, the slip).",
    "The mesh efficiency comes from the asymmetry of motoring and braking (tau_e = tau - (1-eta)|tau| "
    "sg(w_m)); without braking it would scale the inertias.",
)


def write_report(ident: Identification, out_dir: str, base_path: str) -> list[str]:
    """Write DIR/report.md and the PNGs; returns the files written."""
    os.makedirs(out_dir, exist_ok=True)
    rec, res = ident.record, ident.fit
    files = []
    plots = _plots(ident, out_dir)
    files += plots
    lines = [f"# Identification of {ident.base.name} from {os.path.basename(rec.source)}", "",
             f"BASE: `{base_path}`. Record: {rec.n} rows, {rec.n * rec.dt:.2f} s at {1e3 * rec.dt:g} ms (the measured "
             "speeds, the reported motor torque and the coil current; never the `_true` columns)."]
    train = ident.problem
    lines.append(f"Fitted on {len(res.segments)} segments of {(res.segments[0].k1 - res.segments[0].k0) * rec.dt:g} s "
                 f"(each restarting from its own fitted initial speeds), windows of {train.W} periods"
                 + (f"; held out {ident.hold_out[0]:.2f} .. {ident.hold_out[1]:.2f} s." if ident.hold_out else "."))
    lines += ["", f"Fit: cost {res.cost0:.4g} -> {res.cost:.4g} in {res.iterations} iterations ({res.evaluations} "
              f"simulations with sensitivities, {res.substeps} substeps per period), {res.wall:.1f} s; coil fit "
              f"{ident.wall.get('coil', math.nan):.1f} s. Residual rms of the window-mean speeds: "
              + ", ".join(f"{c} {v:.3g} rad/s" for c, v in res.rms.items())
              + f" (the encoders' quantisation alone: {train.sigma0:.3g} rad/s)."]
    lines += ["", "## Parameters", ""] + parameter_rows(ident)
    lines += ["", "## What the record determines", ""] + [f"- {s}" for s in STRUCTURE]
    poor = [v for v in ident.values if v.identified and math.isfinite(v.rel_sigma) and v.rel_sigma > POOR]
    held = [v for v in ident.values if not v.identified]
    lines += ["", "Poorly determined (relative sigma above 5 %) and what would excite them:", ""]
    lines += [f"- {v.label} ({v.dotted()}): {100 * v.rel_sigma:.2g} %: {v.hint}" for v in poor] or ["- none"]
    lines += ["", "Held at BASE or adjusted:", ""]
    lines += [f"- {v.label} ({v.dotted()}): {v.note}" for v in held] or ["- none"]
    cor = correlations(ident)
    lines += ["", f"Correlations of the fitted parameters with |r| >= {STRONG} (they trade against each other; the "
              "intervals above already include it):", ""]
    lines += [f"- {a} / {b}: {r:+.3f}" for a, b, r in cor] or ["- none"]
    for note in ident.notes:
        lines.append(f"- note: {note}")
    if ident.validation is not None:
        v, vb = ident.validation, ident.validation_base
        lines += ["", f"## Validation on the held-out part ({ident.hold_out[0]:.2f} .. {ident.hold_out[1]:.2f} s)", "",
                  "One free simulation over the held-out part (initial speeds fitted to its first 0.2 s), "
                  "NRMSE = rms(measured - simulated) / std(measured), window means:", "",
                  "| speed | NRMSE fitted | NRMSE BASE |", "|---|---|---|"]
        for c in ("w_m", "w_f", "w_o"):
            lines.append(f"| {c} | {v['nrmse_' + c]:.4f} | {vb['nrmse_' + c]:.4f} |")
    lines += ["", f"## Coil: tau_coil {ident.coil.tau * 1e3:.4g} ms"
              + (f", slew {ident.coil.slew:.4g} A/s" if ident.coil.fitted_slew else "")
              + f" from {ident.coil.samples} samples, residual rms {ident.coil.rms * 1e3:.3g} mA", ""]
    for path, caption in plots_captions(plots):
        lines += [f"![{caption}]({os.path.basename(path)})", "", f"*{caption}*", ""]
    path = os.path.join(out_dir, "report.md")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
    return [path] + files


CAPTIONS = {
    "validation.png": "Held-out part: measured window-mean speeds against the simulation with the fitted and with "
                      "BASE's numbers",
    "residuals.png": "Fit residuals (simulated - measured window-mean speeds) over time and their distribution",
    "coil.png": "Coil current: measured (clutch driver feedback, 10 ms) against the fitted coil model",
}


def plots_captions(files: list[str]) -> list[tuple[str, str]]:
    return [(f, CAPTIONS[os.path.basename(f)]) for f in files]


def _save(plt, fig, out_dir: str, name: str) -> str:
    fig.suptitle(CAPTIONS[name], fontsize=10)
    fig.tight_layout()
    path = os.path.join(out_dir, name)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _plots(ident: Identification, out_dir: str) -> list[str]:
    try:
        from hil.analysis.plots import PlotsUnavailable, _dec, _plt
    except ImportError:  # pragma: no cover
        return []
    try:
        plt = _plt()
    except PlotsUnavailable:
        return []
    files = []
    res = ident.fit
    if ident.validation is not None:
        v, vb = ident.validation, ident.validation_base
        fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
        for ax, c in zip(axes, ("w_m", "w_f", "w_o")):
            t, m, s, sb = _dec(v["t"], v[c], v[c + "_sim"], vb[c + "_sim"])
            ax.plot(t, m, color="0.2", lw=1.0, label="measured")
            ax.plot(t, s, color="tab:blue", lw=0.9, label=f"fitted (NRMSE {v['nrmse_' + c]:.3g})")
            ax.plot(t, sb, color="tab:red", lw=0.7, ls="--", label=f"BASE (NRMSE {vb['nrmse_' + c]:.3g})")
            ax.set_ylabel(f"{c} (rad/s)")
            ax.grid(alpha=0.3)
            ax.legend(loc="upper right", fontsize=8)
        axes[-1].set_xlabel("t (s)")
        files.append(_save(plt, fig, out_dir, "validation.png"))
    fig, axes = plt.subplots(3, 2, figsize=(12, 8), gridspec_kw={"width_ratios": [4, 1]})
    q = ident.problem.sigma0
    for row, c in enumerate(("w_m", "w_f", "w_o")):
        r = res.residuals[c]
        t, rr = _dec(res.window_t, r)
        axes[row, 0].plot(t, rr, lw=0.4, color="tab:blue")
        axes[row, 0].set_ylabel(f"{c} residual (rad/s)")
        axes[row, 0].grid(alpha=0.3)
        lim = max(4 * q, float(np.percentile(np.abs(r), 99.9)))
        axes[row, 1].hist(np.clip(r, -lim, lim), bins=60, range=(-lim, lim), color="tab:blue", alpha=0.7,
                          density=True, label="residuals")
        x = np.linspace(-lim, lim, 200)
        axes[row, 1].plot(x, np.exp(-0.5 * (x / q) ** 2) / (q * math.sqrt(2 * math.pi)), color="k", lw=0.8,
                          label="quantisation")
        axes[row, 1].legend(fontsize=7)
    axes[-1, 0].set_xlabel("t (s)")
    files.append(_save(plt, fig, out_dir, "residuals.png"))
    rec, coil = ident.record, ident.coil
    m = np.isfinite(rec.i_meas)
    fig, axes = plt.subplots(2, 1, figsize=(11, 5.5), sharex=True)
    t, icmd, isim = _dec(rec.t, rec.i_cmd, coil.i_sim)
    axes[0].plot(t, icmd, color="0.6", lw=0.6, label="setpoint i_cmd")
    axes[0].plot(t, isim, color="tab:blue", lw=0.8, label="fitted coil model")
    tm, im = _dec(rec.t[m], rec.i_meas[m])
    axes[0].plot(tm, im, ".", ms=1.5, color="k", label="measured (10 ms)")
    axes[0].set_ylabel("i (A)")
    axes[0].legend(fontsize=8, loc="upper left")
    axes[0].grid(alpha=0.3)
    tr, rr = _dec(rec.t[m], coil.i_sim[m] - rec.i_meas[m])
    axes[1].plot(tr, 1e3 * rr, ".", ms=1.5)
    axes[1].set_ylabel("model - measured (mA)")
    axes[1].set_xlabel("t (s)")
    axes[1].grid(alpha=0.3)
    files.append(_save(plt, fig, out_dir, "coil.png"))
    return files
