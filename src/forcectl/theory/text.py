"""Gain reports as text and JSON."""
from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Sequence
import numpy as np
from forcectl.theory.check import GainSuggestion
from forcectl.theory.conditions import ASSUMPTIONS, GainReport


# ---------------------------------------------------------------------------------- printing
def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return str(v)
    return f"{v:.4g}"


def _vec(v: Sequence[float]) -> str:
    v = list(v)
    if len(v) > 1 and all(abs(x - v[0]) < 1e-15 for x in v):
        return f"{v[0]:g} I"
    if len(v) == 1:
        return f"{v[0]:g}"
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


def format_report(rep: GainReport) -> str:
    """The plain-text table of ``forcectl gains check``: every quantity and every condition."""
    rb, reg, lim, ref, g = rep.robot, rep.region, rep.limit, rep.reference, rep.gains
    used = rep.bounds
    L: list[str] = [f"Theorem 3.1 check: scenario {rep.scenario}",
                    f"gains: Lambda = {_vec(g['Lambda'])}, K_R = {_vec(g['K_R'])}, k_d = {g['k_d']:g}, "
                    f"k_f = {g['k_f']:g}, xi = {_vec(g['xi'])}, beta = {g['beta']:g}, T = {g['T']:g} s", "",
                    "joint domain (Properties 2.1, 2.4; eq. 49)", "  " + rb.search.describe()]
    for name, e, unit in (("lambda_h = min_q lambda_min(H)", rb.lambda_h, "kg m^2"),
                          ("lambda_H = max_q lambda_max(H)", rb.lambda_H, "kg m^2"),
                          ("k_c = max_q max_|x|=1 ||C(q,x)||", rb.k_c, "kg m^2")):
        side = "-" if e.kind == "min" else "+"
        L.append(f"  {name:36s} {_fmt(e.value):>10s} {unit:7s} search error {side}{_fmt(e.error_bound)} "
                 f"(grid {_fmt(e.grid_value)}, at q = {_vec(e.q)})")
    L.append(f"  {'k_c upper bound (Frobenius)':36s} {_fmt(rb.k_c_frobenius):>10s} kg m^2")
    L.append(f"  {'lambda_d = lambda_max(D) (49)':36s} {_fmt(rb.lambda_d):>10s} N m s/rad")
    if not rb.certified:
        L.append("  NOT CERTIFIED: the search error of lambda_h exceeds lambda_h (a coarse grid over many joints)")
    vb = rep.visited
    if vb is not None:
        state = ("used by (43)-(44)" if rep.visited_used else
                 "NOT CERTIFIED (search error >= lambda_h, or its q~ bound leaves the cubes): not used")
        L += ["", f"visited region ({state}): {vb.search.describe()}"]
        for name, e, unit in (("lambda_h", vb.lambda_h, "kg m^2"), ("lambda_H", vb.lambda_H, "kg m^2"),
                              ("k_c", vb.k_c, "kg m^2")):
            side = "-" if e.kind == "min" else "+"
            L.append(f"  {name:36s} {_fmt(e.value):>10s} {unit:7s} search error {side}{_fmt(e.error_bound)}")
    elif math.isfinite(rep.visited_radius):
        L.append(f"  visited region: q~_max + half a pose step = {_fmt(rep.visited_radius)} rad, as large as the "
                 f"joint box: the joint box is the visited region")
    if not rep.visited_used:
        L.append("  (43)-(44) use the joint-box bounds" + ("" if rb.certified else " as estimates (not certified)"))
    L += ["", f"reference: {len(ref.times)} poses over t in [{ref.times[0]:g}, {ref.times[-1]:g}] s"]
    for name, vals, unit in (("lambda_min(H(q_d))", ref.lambda_min_H, "kg m^2"),
                             ("h_n, inertia along J_phi^T", ref.h_normal, "kg m^2"),
                             ("m_eff = 1/(J_phi H^-1 J_phi^T)", ref.m_eff, "kg"),
                             ("||qdot_d||", ref.qdot_d_norm, "rad/s"),
                             ("||J+||", ref.jpinv_norm, "1/m"),
                             ("max_|w|=1 ||Q'[w]||", ref.dQ_norm, "1/rad"),
                             ("max_|w|=1 ||J+'[w]||", ref.dJpinv_norm, "1/(m rad)")):
        L.append(f"  {name:36s} min {_fmt(min(vals)):>10s}   max {_fmt(max(vals)):>10s}  {unit}")
    L += ["", f"region (33)-(41): a = {_fmt(reg.a)} (||x(0)|| = {_fmt(reg.x0_norm)}), lambda_1 = {_fmt(reg.lambda_1)}, "
              f"lambda_2 = {_fmt(reg.lambda_2)}, x_max = sqrt(lambda_2/lambda_1) a = {_fmt(reg.x_max)}",
          f"  {'bound':44s} {'a':>10s} {'a -> 0':>10s}"]
    rows = [("z_max", "z_max", "rad"), ("q~_max", "q_tilde_max", "rad"), ("max_t ||qdot_d||", "qdot_d_max", "rad/s"),
            ("a_max >= ||qdot_d - Lambda(q^ - q_d)||", "a_max", "rad/s"), ("b_max = xi_max x_max", "b_max", "N s"),
            ("qdot_r_max >= ||qdot_r||", "qdot_r_max", "rad/s"),
            ("mu1 (45)", "mu1", ""), ("mu2 (46)", "mu2", ""), ("mu3 (47)", "mu3", ""),
            ("M_e (35)-(36)", "M_e", "1/s"), ("mu4 = M_e lambda_H (48)", "mu4", ""),
            ("alpha = mu2 + (lambda_d + mu3 + mu4)^2/4", "alpha", "")]
    for name, attr, unit in rows:
        L.append(f"  {name:44s} {_fmt(getattr(reg, attr)):>10s} {_fmt(getattr(lim, attr)):>10s} {unit}")
    L += ["", f"  {'condition':22s} {'lhs':>11s} {'rhs':>11s} {'margin':>11s}  verdict      inequality"]
    for c in rep.conditions:
        tag = ("holds" if c.holds else "FAILS") + (" *" if c.required else "")
        L.append(f"  {c.key:22s} {_fmt(c.lhs):>11s} {_fmt(c.rhs):>11s} {_fmt(c.margin):>11s}  {tag:11s}  {c.label}")
    L.append("  (* = required by Theorem 3.1; margin > 0 holds, < 0 fails)")
    c = used.lambda_d + lim.mu3 + lim.mu4
    kmax = float(np.max(g["K_R"]))
    L += ["", f"even as a -> 0, (43) needs lambda_min(K_R) > {_fmt(lim.mu1 + 1)} and (44) needs k_d > "
              f"{_fmt((kmax + lim.alpha) / used.lambda_h_bound)} for this K_R (alpha -> {_fmt(lim.alpha)}, "
              f"c = lambda_d + mu3 + mu4 -> {_fmt(c)}, of which beta lambda_H = {_fmt(g['beta'] * used.lambda_H.conservative)})",
          f"largest radius a for which (43)-(44) hold with these gains: "
          + (_fmt(rep.certified_radius) if rep.certified_radius > 0 else "none"),
          f"frozen linearisation stable at every reference pose for k_d > {_fmt(rep.frozen_kd)} (this K_R)", "",
          f"Theorem 3.1, (43)-(44): {'hold' if rep.theorem_holds else 'FAIL'}; practical (reference poses, frozen "
          f"linearisation, both sample-time figures): {'hold' if rep.practical_holds else 'FAIL'}"]
    extra = [a for a in rep.assumptions if a not in ASSUMPTIONS]
    if extra:
        L += ["", "notes:"] + [f"  - {a}" for a in extra]
    L += ["", "bounds used:"] + [f"  - {a}" for a in ASSUMPTIONS]
    return "\n".join(L)


def format_suggestion(sug: GainSuggestion) -> str:
    """The ``--suggest`` block."""
    L = [f"suggested gains for a = {_fmt(sug.radius)} (margin {100 * sug.margin:g} % on each lower bound)",
         f"  (43)-(44):                  K_R = {_fmt(sug.K_R)} I, k_d = {_fmt(sug.k_d)}"
         f"   T(k_d + lambda_max(Lambda)) = {_fmt(sug.step_ratio)}",
         f"  proof bound, best split:    K_R = {_fmt(sug.proof_K_R)} I, k_d = {_fmt(sug.proof_k_d)}"
         f"   T(k_d + lambda_max(Lambda)) = {_fmt(sug.proof_step_ratio)}",
         f"  practical (all checks):     K_R = {_fmt(sug.practical_K_R)} I, k_d = {_fmt(sug.practical_k_d)}"
         f"   T(k_d + lambda_max(Lambda)) = {_fmt(sug.practical_step_ratio)}",
         *(f"    {c.describe()}" for c in sug.practical_checks),
         f"  T lambda_max(H^-1 (K_R + D)) of the three: {', '.join(_fmt(v) for v in sug.velocity_step_ratios)}",
         "  sample-time bounds used: explicit-Euler observer update T(k_d + lambda_max(Lambda)) < 2 (warning above 1); "
         "zero-order-hold velocity loop T lambda_max(H^-1 (K_R + D)) < 2"]
    L += [f"warning: {w}" for w in sug.warnings]
    return "\n".join(L)


def save_report(rep: GainReport, path: str | Path, suggestion: GainSuggestion | None = None) -> Path:
    """Write the report (and a suggestion) as JSON."""
    from forcectl.util.jsonable import jsonable as _jsonable

    d = rep.to_dict()
    if suggestion is not None:
        d["suggestion"] = asdict(suggestion)
    p = Path(path)
    p.write_text(json.dumps(_jsonable(d), indent=2))
    return p

