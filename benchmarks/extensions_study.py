"""The paper's future work, measured: the adaptive variant and the estimated force against the paper.

    python benchmarks/extensions_study.py [--scenario a465-testbed] [--out runs/extensions] [--jobs 2]

Runs on one scenario (default ``a465-testbed``: model error, encoder quantisation, force-sensor noise,
compliant wall with friction) the paper's controller, ``hybrid_observer_adaptive``, and both with
``force_source: estimated``; both with ideal sensors (no quantisation, no noise) and with coarse ones
(10x the encoder step, 5x the force noise) to show what the sensors cost; and the adaptive variant's
ablations (docs/extensions.md): its learnt correction applied in full (``force_component: kept``), P on
all of it (``force_component: removed``), without the contact-friction term (``gamma_contact: 0``), with
a uniform inertial gain (``inertial_gain: uniform``), the previous release's default (all four at once,
with its gains γ_inertial = 5, γ_coulomb = 40), and with the coarse sensors without the dead zone
(``dead_zone: 0``).
Prints a table (RMS q̃, RMS ‖x − x_d‖, RMS Δλ and its parts below/above 0.5 Hz, RMS(λ̂ − λ) and its
mean, the bias) and writes ``extensions_compare.png`` (position error and force error over time)
and ``extensions_parameters.png`` (θ̂ over time against the plant's true values).

This is a study, not a test: each 55 s test-bed run takes tens of seconds.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

#: no quantisation, no noise
IDEAL = ["sensors.encoder.resolution=0", "sensors.force.noise=0", "sensors.force.resolution=0"]
#: 10x coarser encoders (40 000 counts per revolution), 5x the force noise (1 N), 0.1 N resolution
COARSE = ["sensors.encoder.resolution=1.571e-4", "sensors.force.noise=1.0", "sensors.force.resolution=0.1"]
#: the adaptive variant's defaults before the contact-friction term and the relative inertial gain
PREVIOUS = ["controller.adaptation.force_component=removed", "controller.adaptation.gamma_contact=0",
            "controller.adaptation.inertial_gain=uniform", "controller.adaptation.gamma_inertial=5",
            "controller.adaptation.gamma_coulomb=40"]
#: split of the force error: below / above this frequency (Hz)
SPLIT_HZ = 0.5

VARIANTS = {
    "paper": [],
    "adaptive": ["controller.type=hybrid_observer_adaptive"],
    "paper+estimated_force": ["controller.force_source=estimated"],
    "adaptive+estimated_force": ["controller.type=hybrid_observer_adaptive", "controller.force_source=estimated"],
    "adaptive (ideal sensors)": ["controller.type=hybrid_observer_adaptive", *IDEAL],
    "paper (ideal sensors)": IDEAL,
    "adaptive (coarse sensors)": ["controller.type=hybrid_observer_adaptive", *COARSE],
    "paper (coarse sensors)": COARSE,
    # the learnt correction applied in full, also in the direction of the force (docs/extensions.md)
    "adaptive (correction kept)": ["controller.type=hybrid_observer_adaptive",
                                   "controller.adaptation.force_component=kept"],
    # P on all of the correction, friction included (docs/extensions.md, the UR5's corners)
    "adaptive (P on all of it)": ["controller.type=hybrid_observer_adaptive",
                                  "controller.adaptation.force_component=removed"],
    # without the contact-friction coefficient (the joints' Coulomb levels absorb the surface's friction)
    "adaptive (no contact friction)": ["controller.type=hybrid_observer_adaptive",
                                       "controller.adaptation.gamma_contact=0"],
    # every body at the same inertial gain
    "adaptive (uniform inertial gain)": ["controller.type=hybrid_observer_adaptive",
                                         "controller.adaptation.inertial_gain=uniform"],
    # the previous release's default
    "adaptive (previous default)": ["controller.type=hybrid_observer_adaptive", *PREVIOUS],
    "adaptive (previous default; coarse sensors)": ["controller.type=hybrid_observer_adaptive", *PREVIOUS, *COARSE],
    # without the dead zone (the variant before it existed)
    "adaptive (coarse sensors; no dead zone)": ["controller.type=hybrid_observer_adaptive",
                                                "controller.adaptation.dead_zone=0", *COARSE],
}


def one(scenario: str, label: str, overrides: list[str], every: int = 20) -> dict:
    from forcectl.control.adaptive import ParameterModel
    from forcectl.errors import DivergenceError
    from forcectl.sim.experiment import build
    from forcectl.results.result import compute_metrics
    from forcectl.scenario import load_scenario

    sc = load_scenario(scenario, overrides)
    exp = build(sc)
    ctrl = exp.controller
    lam_hat: list[float] = []
    thetas: list[tuple[float, np.ndarray]] = []
    update = ctrl.update
    k = [0]

    def record(t, q, f):
        tau = update(t, q, f)
        lh = getattr(ctrl, "lambda_hat", None)
        lam_hat.append(float(lh[0]) if lh is not None and lh.size else np.nan)
        th = getattr(ctrl, "theta", None)
        if th is not None and k[0] % every == 0:
            thetas.append((t, np.r_[th, ctrl.mu_hat]))
        k[0] += 1
        return tau

    ctrl.update = record
    t0 = time.perf_counter()
    status = "ok"
    try:
        res = exp.simulate()
    except DivergenceError as exc:
        res, status = exc.result, f"diverged at {exc.time:.3f} s ({exc.quantity})"
    wall = time.perf_counter() - t0
    m = compute_metrics(res, v_tolerance=sc.metrics.v_tolerance)
    sel = res.t >= m["t_from"]
    lam = res["lambda"][:, 0]
    est = np.array(lam_hat[: len(res.t)])
    row = {"variant": label, "status": status, "wall_s": wall,
           "rms_q_tilde": m["rms_q_tilde"], "rms_cartesian_error": m["rms_cartesian_error"],
           "rms_delta_lambda": m["rms_delta_lambda"]}
    d_lam = lam[sel] - res["lambda_d"][sel, 0]
    if d_lam.size > 30:  # the force error below and above SPLIT_HZ (zero-phase 2nd-order Butterworth)
        from scipy.signal import butter, filtfilt

        b, a = butter(2, SPLIT_HZ, fs=1.0 / sc.timing.T)
        low = filtfilt(b, a, d_lam)
        row["rms_d_lambda_low"] = float(np.sqrt(np.mean(low ** 2)))
        row["rms_d_lambda_high"] = float(np.sqrt(np.mean((d_lam - low) ** 2)))
    if np.isfinite(est).any():
        err = est[sel] - lam[sel]
        row["rms_lambda_hat_error"] = float(np.sqrt(np.nanmean(err ** 2)))
        row["mean_lambda_hat_error"] = float(np.nanmean(err))
    trace = {"t": res.t.tolist(), "e_x": np.linalg.norm(res["x"] - res["xd"], axis=1).tolist(),
             "d_lambda": (lam - res["lambda_d"][:, 0]).tolist(), "t_from": m["t_from"]}
    if thetas:
        pm = ctrl.params
        trace["theta_t"] = [t for t, _ in thetas]
        trace["theta"] = np.stack([th for _, th in thetas]).tolist()
        mu = float(sc.plant.friction) if getattr(sc.plant, "friction", None) is not None else np.nan
        trace["theta_true"] = np.r_[ParameterModel.true_parameters(exp.plant_robot), mu].tolist()
        trace["theta_names"] = pm.names + ["mu_contact"]
    return {"row": row, "trace": trace}


def figures(out: Path, runs: dict[str, dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for label, r in runs.items():
        if "(" in label:  # the sensor and ablation variants: in the table only
            continue
        tr = r["trace"]
        t = np.asarray(tr["t"])
        a1.semilogy(t, np.maximum(np.asarray(tr["e_x"]), 1e-7), lw=0.8, label=label)
        a2.plot(t, tr["d_lambda"], lw=0.6, label=label)
    a1.set_ylabel("‖x − x_d‖ [m]")
    a2.set_ylabel("Δλ = λ − λ_d [N]")
    a2.set_xlabel("t [s]")
    a1.legend(fontsize=7)
    a1.set_title("position error and force tracking: the paper's controller and its extensions")
    a2.set_ylim(-10, 10)
    fig.tight_layout()
    fig.savefig(out / "extensions_compare.png", dpi=110)
    plt.close(fig)
    adaptive = runs.get("adaptive")
    if adaptive and "theta" in adaptive["trace"]:
        tr = adaptive["trace"]
        names = tr["theta_names"]
        th = np.asarray(tr["theta"])
        true = np.asarray(tr["theta_true"])
        keep = [i for i, nme in enumerate(names) if nme.split("_")[0] in ("m", "mcx", "mcz", "viscous", "coulomb",
                                                                           "armature", "mu")
                and (np.ptp(th[:, i]) > 1e-9 or abs(true[i] - th[0, i]) > 1e-9)]
        cols = 4
        rows = int(np.ceil(len(keep) / cols))
        fig, axes = plt.subplots(rows, cols, figsize=(12, 2.0 * rows), sharex=True)
        for ax, i in zip(np.ravel(axes), keep):
            ax.plot(tr["theta_t"], th[:, i], lw=1.0, label="estimate")
            ax.axhline(true[i], color="k", ls="--", lw=0.8, label="plant")
            ax.set_title(names[i], fontsize=8)
            ax.tick_params(labelsize=7)
        for ax in np.ravel(axes)[len(keep):]:
            ax.axis("off")
        np.ravel(axes)[0].legend(fontsize=7)
        fig.suptitle("hybrid_observer_adaptive: parameter estimates θ̂(t) and the plant's true values", fontsize=10)
        fig.tight_layout()
        fig.savefig(out / "extensions_parameters.png", dpi=110)
        plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="a465-testbed")
    ap.add_argument("--out", default="runs/extensions")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], help="extra override for every run")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    labels = [v for v in args.variants.split(",") if v]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as ex:
        futs = {lab: ex.submit(one, args.scenario, lab, VARIANTS[lab] + args.set) for lab in labels}
        runs = {lab: f.result() for lab, f in futs.items()}
    cols = ["variant", "rms_q_tilde", "rms_cartesian_error", "rms_delta_lambda", "rms_d_lambda_low",
            "rms_d_lambda_high", "rms_lambda_hat_error",
            "mean_lambda_hat_error", "status", "wall_s"]
    print(f"scenario {args.scenario}" + (f" with {args.set}" if args.set else ""))
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for lab in labels:
        r = runs[lab]["row"]
        cells = [f"{r[c]:.3g}" if isinstance(r.get(c), float) else str(r.get(c, "–")) for c in cols]
        print("| " + " | ".join(cells) + " |")
    (out / "extensions.json").write_text(json.dumps({lab: runs[lab]["row"] for lab in labels}, indent=1))
    figures(out, runs)
    print(f"wrote {out}/extensions_compare.png, extensions_parameters.png, extensions.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
