#!/usr/bin/env python3
"""The tables and trend checks of docs/results.md, from a sweep's run folders.

    python3 scripts/results_tables.py out/results            # markdown tables, then the checks
    python3 scripts/results_tables.py out/results --csv F    # also one row per point into F
    python3 scripts/results_tables.py out/results --reference out/r5single
                                    # also the suspensions beside one capsule of their R

Reads every DIR/*/summary.json that `capsflow run` wrote (finished points only, so it works
while the sweep is still running), groups the points by φ (N = 1 is the single capsule) and
prints, per group, one row per (Ca, Bq): the fit D̄, t_L, ω with their errors, the steady θ
and radii, μ_r (the paper's, from Σ^p = Σ^e + Σ^v), the wall μ_r, Σ^v/Σ^p, Ca_eff and whether
the fit converged. Then it tests the paper's claims that the data can decide (each line says
which points it used) so that the verdicts in docs/results.md are recomputed, not retyped.
Standard library only.
"""

import argparse
import csv
import glob
import json
import math
import os
import sys


def run_extremes(run_dir):
    """The largest |ΔV/V| over the run and the closest approach of two membranes (Δx), from
    suspension.csv (written for every run; min_gap is inf for one capsule)."""
    vmax, gap = math.nan, math.nan
    path = os.path.join(run_dir, "suspension.csv")
    if os.path.exists(path):
        with open(path) as f:
            rd = csv.DictReader(f)
            vols, gaps = [], []
            for row in rd:
                vols.append(abs(float(row["max_volume_error"])))
                gaps.append(float(row["min_gap"]))
        if vols:
            vmax, gap = max(vols), min(gaps)
    return vmax, gap


def stress_rise(run_dir):
    """t/t* at which Σ^v_xz, Σ^e_xz and Σ^p_xz first reach half of their steady value (the mean over
    the last fifth of suspension.csv): the paper's Fig. 5 claim that the viscous stress
    rises almost at once and the elastic one slowly."""
    path = os.path.join(run_dir, "suspension.csv")
    if not os.path.exists(path):
        return math.nan, math.nan, math.nan
    with open(path) as f:
        rows = [
            (float(r["time"]), float(r["sxz_viscous"]), float(r["sxz_elastic"]), float(r["sxz_particle"]))
            for r in csv.DictReader(f)
        ]
    if len(rows) < 10:
        return math.nan, math.nan, math.nan
    tail = rows[len(rows) * 4 // 5 :]
    out = []
    for k in (1, 2, 3):
        steady = sum(r[k] for r in tail) / len(tail)
        t = next((r[0] for r in rows[1:] if steady != 0 and r[k] / steady >= 0.5), math.nan)
        out.append(t)
    return tuple(out)


def load(folder):
    rows = []
    for path in sorted(glob.glob(os.path.join(folder, "*", "summary.json"))):
        with open(path) as f:
            s = json.load(f)
        if s.get("fit_error") is not None and s.get("D_bar") is None:
            continue
        inp = s["inputs"]
        g = lambda k: s.get(k) if s.get(k) is not None else math.nan
        m = lambda k: (s.get(k) or {}).get("mean", math.nan)
        vmax, gap = run_extremes(os.path.dirname(path))
        t_v, t_e, t_p = stress_rise(os.path.dirname(path))
        # the paper's ⟨A⟩: capsflow's average of the per-capsule fits that converged (run
        # folders written before that average left out unconverged fits: `capsflow fit DIR`)
        per = s.get("per_capsule") or {}
        pm = lambda k: (per.get(k) or {}).get("mean", math.nan)
        cap = (
            {"D_bar_cap": pm("D_bar"), "t_L_cap": pm("t_L"), "omega_cap": pm("omega"),
             "n_conv": per.get("converged", 0)}
            if inp["N"] > 1
            else {}
        )
        rows.append(
            {
                "run": os.path.basename(os.path.dirname(path)),
                "N": inp["N"],
                "phi": inp["phi"],
                "R": inp["R"],
                "Ca": inp["Ca"],
                "Bq": inp["Bq"],
                "D_bar": g("D_bar"),
                "D_bar_err": g("D_bar_err"),
                "t_L": g("t_L"),
                "t_L_err": g("t_L_err"),
                "omega": g("omega"),
                "omega_err": g("omega_err"),
                "theta": m("theta"),
                "D": m("D"),
                "r1": m("r1") / inp["R"],
                "r2": m("r2") / inp["R"],
                "r3": m("r3") / inp["R"],
                "mu_r": g("mu_r"),
                "mu_r_wall": g("mu_r_wall"),
                "sv_sp": g("sigma_v_over_sigma_p"),
                "Ca_eff": g("Ca_eff"),
                **cap,
                "max_volume_error": vmax,
                "t_half_viscous": t_v,
                "t_half_elastic": t_e,
                "t_half_particle": t_p,
                "min_gap": gap,
                "converged": bool(s.get("converged")),
                "wall_s": g("wall_clock_s"),
                "steps": g("steps"),
            }
        )
    return rows


def group_label(r):
    return "single capsule" if r["N"] == 1 else f"phi = {r['phi']:.2g} (N = {r['N']})"


def fmt(x, digits=4):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "NaN"
    return f"{x:.{digits}g}"


def md_row(cells):
    return "| " + " | ".join(cells) + " |"


def lone_capsule(reference, r):
    """The run of `reference` (one capsule) at r's Ca, Bq and R, or None."""
    return next(
        (a for a in reference or [] if (a["Ca"], a["Bq"], a["R"]) == (r["Ca"], r["Bq"], r["R"])),
        None,
    )


def table(rows):
    out = []
    groups = {}
    for r in rows:
        groups.setdefault((r["N"] > 1, round(r["phi"], 2)), []).append(r)
    for key in sorted(groups):
        g = sorted(groups[key], key=lambda r: (r["Ca"], r["Bq"]))
        out.append(f"\n{group_label(g[0])}, R = {g[0]['R']:g}\n")
        out.append(
            "| Ca | Bq | D̄ | t_L | ω | steady D | θ (rad) | r1/R | r2/R | r3/R | μ_r | μ_r walls "
            "| Σ^v/Σ^p | Ca_eff | max ΔV/V | min gap | fit | wall s |"
        )
        out.append("|" + "---|" * 18)
        for r in g:
            out.append(
                md_row(
                    [
                        fmt(r["Ca"], 3),
                        fmt(r["Bq"], 3),
                        f"{fmt(r['D_bar'])} ± {fmt(r['D_bar_err'], 2)}",
                        f"{fmt(r['t_L'])} ± {fmt(r['t_L_err'], 2)}",
                        f"{fmt(r['omega'])} ± {fmt(r['omega_err'], 2)}",
                        fmt(r["D"]),
                        fmt(r["theta"]),
                        fmt(r["r1"]),
                        fmt(r["r2"]),
                        fmt(r["r3"]),
                        fmt(r["mu_r"], 5),
                        fmt(r["mu_r_wall"], 5),
                        fmt(r["sv_sp"], 3),
                        fmt(r["Ca_eff"], 4),
                        fmt(r["max_volume_error"], 2),
                        fmt(r["min_gap"], 3),
                        "yes" if r["converged"] else "no",
                        fmt(r["wall_s"], 4),
                    ]
                )
            )
    return "\n".join(out)


def suspension_table(rows, reference):
    """Per suspension group, one row per (Ca, Bq) beside the lone capsule of `reference` (run
    folders of one capsule of the suspensions' R in the same box, at the same Ca, Bq and run
    length): the paper's capsule averages over the converged per-capsule fits, and their
    ratio to the lone capsule's D̄."""
    out = []
    sus = by(rows, False)
    for phi in sorted({round(r["phi"], 2) for r in sus}):
        g = sorted((r for r in sus if round(r["phi"], 2) == phi), key=lambda r: (r["Ca"], r["Bq"]))
        out.append(f"\nphi = {phi:g} (N = {g[0]['N']}, R = {g[0]['R']:g}) against one capsule of R = {g[0]['R']:g}\n")
        out.append(
            "| Ca | Bq | one capsule: D̄ / t_L / ω / θ | D̄ of ⟨D⟩(t) | ⟨D̄⟩ (converged capsules) "
            "| ratio to one capsule | ⟨t_L⟩ | ⟨ω⟩ | μ_r | μ_r walls | Σ^v/Σ^p | ⟨θ⟩ | min gap "
            "| capsules converged |"
        )
        out.append("|" + "---|" * 14)
        for r in g:
            one = lone_capsule(reference, r)
            lone = (
                " / ".join(fmt(one[k], 4 if k == "D_bar" else 3) for k in ("D_bar", "t_L", "omega", "theta"))
                + ("" if one["converged"] else " (fit not converged)")
                if one
                else "not run"
            )
            ratio = (
                f"{r['D_bar_cap'] / one['D_bar']:.2f}" if one and one["D_bar"] > 0 else "NaN"
            )
            out.append(
                md_row(
                    [
                        fmt(r["Ca"], 3),
                        fmt(r["Bq"], 3),
                        lone,
                        fmt(r["D_bar"]),
                        fmt(r["D_bar_cap"]),
                        ratio,
                        fmt(r["t_L_cap"], 3),
                        fmt(r["omega_cap"], 3),
                        fmt(r["mu_r"], 4),
                        fmt(r["mu_r_wall"], 4),
                        fmt(r["sv_sp"], 3),
                        fmt(r["theta"], 3),
                        fmt(r["min_gap"], 3),
                        f"{r['n_conv']} of {r['N']}",
                    ]
                )
            )
    return "\n".join(out)


def by(rows, single):
    return [r for r in rows if (r["N"] == 1) == single]


def checks(rows, reference=None):
    """The paper's claims that these points can decide, each as a printed verdict. With
    `reference` (one capsule at the suspensions' R) the suspensions' ⟨D̄⟩ is also compared
    with it."""
    lines = []
    s = by(rows, True)
    cas = sorted({r["Ca"] for r in s})
    bqs = sorted({r["Bq"] for r in s})

    def at(ca, bq, group=s):
        for r in group:
            if r["Ca"] == ca and r["Bq"] == bq:
                return r
        return None

    def along_ca(bq):
        """The single-capsule points at this Bq that have run, in order of Ca."""
        return [v for v in (at(ca, bq) for ca in cas) if v is not None]

    def along_bq(ca):
        """The single-capsule points at this Ca that have run, in order of Bq."""
        return [v for v in (at(ca, bq) for bq in bqs) if v is not None]

    def monotone(values, falling):
        pairs = list(zip(values, values[1:]))
        return all((b < a) if falling else (b > a) for a, b in pairs)

    # D̄ falls with Bq, at every Ca (single capsule).
    for key, label, falling in [
        ("D_bar", "D̄ falls with Bq", True),
        ("theta", "θ falls with Bq", True),
        ("t_L", "t_L rises with Bq", False),
    ]:
        ok, seen = [], []
        for ca in cas:
            vals = [at(ca, bq) for bq in bqs]
            if any(v is None for v in vals) or len(vals) < 2:
                continue
            seen.append(ca)
            ok.append(monotone([v[key] for v in vals], falling))
        if seen:
            lines.append(
                f"single capsule, {label} at every Ca: {sum(ok)} of {len(seen)} Ca "
                f"({', '.join(f'{c:g}' + ('' if o else ' NO') for c, o in zip(seen, ok))})"
            )
    # t_L falls with Ca at each Bq.
    for bq in bqs:
        vals = along_ca(bq)
        if len(vals) >= 2:
            tl = [v["t_L"] for v in vals]
            lines.append(
                f"single capsule, Bq = {bq:g}: t_L against Ca = "
                + ", ".join(fmt(t, 3) for t in tl)
                + (" (falls)" if monotone(tl, True) else " (not monotonic)")
            )
    # θ against Ca at each Bq: monotone or not.
    for bq in bqs:
        vals = along_ca(bq)
        if len(vals) >= 3:
            th = [v["theta"] for v in vals]
            kind = (
                "falls"
                if monotone(th, True)
                else "rises"
                if monotone(th, False)
                else "non-monotonic"
            )
            lines.append(
                f"single capsule, Bq = {bq:g}: θ against Ca = "
                + ", ".join(fmt(t, 3) for t in th)
                + f" ({kind})"
            )
    # ω: spread over Bq at each Ca, against its spread over Ca.
    for ca in cas:
        vals = [v for v in along_bq(ca) if not math.isnan(v["omega"])]
        if len(vals) >= 2:
            om = [v["omega"] for v in vals]
            lines.append(
                f"single capsule, Ca = {ca:g}: ω over Bq = "
                + ", ".join(fmt(o, 3) for o in om)
                + f" (max/min {max(om) / min(om):.2f})"
                if min(om) > 0
                else f"single capsule, Ca = {ca:g}: ω over Bq = " + ", ".join(fmt(o, 3) for o in om)
            )
    # Radii: r2 changes least.
    for bq in bqs:
        vals = along_ca(bq)
        if vals:
            d1 = max(abs(v["r1"] - 1) for v in vals)
            d2 = max(abs(v["r2"] - 1) for v in vals)
            d3 = max(abs(v["r3"] - 1) for v in vals)
            lines.append(
                f"single capsule, Bq = {bq:g}: largest |r_i/R − 1| over Ca: "
                f"r1 {d1:.3f}, r2 {d2:.3f}, r3 {d3:.3f}"
            )
    # Σ^v rises at once, Σ^e slowly (Fig. 5).
    for ca in cas:
        vals = along_bq(ca)
        if vals:
            lines.append(
                f"single capsule, Ca = {ca:g}: t/t* to half the steady Σ^p (Σ^v, Σ^e) at Bq "
                + ", ".join(
                    f"{v['Bq']:g}: {fmt(v['t_half_particle'], 2)} "
                    f"({fmt(v['t_half_viscous'], 2)}, {fmt(v['t_half_elastic'], 3)})"
                    for v in vals
                )
            )
    # Suspensions against the single capsule: ⟨D̄⟩ ratio at the same Ca and Bq.
    sus = by(rows, False)
    for phi in sorted({round(r["phi"], 2) for r in sus}):
        g = [r for r in sus if round(r["phi"], 2) == phi]
        for bq in bqs:
            ratios = []
            for ca in cas:
                a, b = at(ca, bq), at(ca, bq, g)
                if a and b and a["D_bar"] > 0:
                    ratios.append((ca, b["D_bar_cap"] / a["D_bar"]))
            if ratios:
                lines.append(
                    f"phi = {phi:g}, Bq = {bq:g}: ⟨D̄⟩ (converged capsules) / the single capsule's D̄ at Ca "
                    + ", ".join(f"{c:g}: {q:.2f}" for c, q in ratios)
                )
            lone = []
            for b in sorted((r for r in g if r["Bq"] == bq), key=lambda r: r["Ca"]):
                a = lone_capsule(reference, b)
                if a and a["D_bar"] > 0:
                    lone.append((b["Ca"], b["D_bar_cap"] / a["D_bar"]))
            if lone:
                lines.append(
                    f"phi = {phi:g}, Bq = {bq:g}: ⟨D̄⟩ (converged capsules) / one capsule of the same R at Ca "
                    + ", ".join(f"{c:g}: {q:.2f}" for c, q in lone)
                )
        for bq in bqs:
            mu = [(r["Ca"], r["mu_r"]) for r in sorted(g, key=lambda r: r["Ca"]) if r["Bq"] == bq]
            if mu:
                lines.append(
                    f"phi = {phi:g}, Bq = {bq:g}: μ_r against Ca "
                    + ", ".join(f"{c:g}: {m:.4f}" for c, m in mu)
                )
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder")
    ap.add_argument("--csv", help="also write one row per point into this file")
    ap.add_argument(
        "--reference",
        help="run folders of one capsule at the suspensions' R (DIR/*/summary.json): "
        "also print the suspensions beside it",
    )
    a = ap.parse_args()
    rows = load(a.folder)
    if not rows:
        sys.exit(f"no finished points (summary.json) under {a.folder}")
    print(table(rows))
    reference = None
    if a.reference:
        reference = [r for r in load(a.reference) if r["N"] == 1]
        if not reference:
            sys.exit(f"no finished one-capsule runs (summary.json) under {a.reference}")
        print(suspension_table(rows, reference))
    print("\nChecks:\n")
    print(checks(rows, reference))
    if a.csv:
        with open(a.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
            w.writeheader()
            for r in sorted(rows, key=lambda r: (r["N"] > 1, r["phi"], r["Ca"], r["Bq"])):
                w.writerow(r)


if __name__ == "__main__":
    main()
