#!/usr/bin/env python3
"""An independent reference for `trident frf`: python-control's discrete closed loop.

    reference.py REPORT.json   compare a `trident frf --json` report with the reference
    reference.py --self-test   check python-control and this construction against cases
                               derived by hand (exits non-zero on a mismatch)

The loop (CT on the ideal plant, reference injection on one task axis): CT cancels the
dynamics, so the axis is a double integrator x'' = u. At cycle k the control reads the position
x_k and the velocity v_k and computes u_k = Klp (r_k - x_k) - Kld v_k (the injected reference is
not differentiated: no feed-forward), held constant over one period T (zero-order hold) and
applied `delay_cycles` cycles later. T(z) = X(z)/R(z); the open loop is L = T/(1 - T).

Everything here is built from the report's gains, period and delay alone, with python-control:
the continuous double integrator (outputs x and v) discretized by `control.c2d(.., 'zoh')`, the
delay z^-d in series, the state feedback [Klp, Kld] closed by `control.feedback`, the reference
gain Klp. Its frequency response at the report's frequencies, L's margins by
`control.stability_margins`, and T's -3 dB bandwidth are printed as one JSON object with the
largest gaps of the report's measurement against it (where coherence >= 0.95 in 0.5-50 Hz).
"""

import json
import math
import sys

import numpy as np
import control

BAND_HZ = (0.5, 50.0)
MIN_COHERENCE = 0.95


def closed_loop(klp, kld, period, delay):
    """T(z) = X/R and L(z) = T/(1-T) as discrete transfer functions (python-control)."""
    integrator = control.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], np.eye(2), [[0.0], [0.0]])
    plant = control.c2d(integrator, period, "zoh")  # u -> (x, v), one period's hold
    if delay > 0:
        den = np.zeros(delay + 1)
        den[0] = 1.0
        plant = plant * control.tf([1.0], den, period)  # u applied `delay` cycles late
    # u = u_ext - [Klp, Kld] (x, v); the loop's input is u_ext = Klp r.
    feedback = control.ss([], [], [], [[klp, kld]], dt=period)
    loop = control.feedback(plant, feedback)
    t = control.ss2tf(klp * loop[0, 0])
    # The position loop with the velocity loop closed inside it: algebraically T/(1 - T).
    inner = control.feedback(plant, control.ss([], [], [], [[0.0, kld]], dt=period))
    l = control.ss2tf(klp * inner[0, 0])
    return control.minreal(t, verbose=False), control.minreal(l, verbose=False)


def response(sys_, freqs_hz):
    """The complex frequency response at `freqs_hz` (z = e^{j w T})."""
    omega = 2.0 * math.pi * np.asarray(freqs_hz, dtype=float)
    resp = control.frequency_response(sys_, omega)
    return np.asarray(resp.complex).reshape(-1)


def unwrapped_deg(h):
    return np.degrees(np.unwrap(np.angle(h)))


def bandwidth_hz(t, period, below_db=3.0):
    """Lowest frequency where |T| falls `below_db` under its low-frequency value (None if never
    below the Nyquist frequency)."""
    nyquist = 0.5 / period
    low = 20.0 * math.log10(abs(response(t, [1e-3])[0]))
    grid = np.geomspace(1e-2, nyquist * 0.999, 20000)
    db = 20.0 * np.log10(np.abs(response(t, grid))) - low
    below = np.nonzero(db < -below_db)[0]
    if below.size == 0:
        return None
    i = below[0]
    lo, hi = grid[i - 1], grid[i]
    for _ in range(60):  # bisection on the continuous response
        mid = 0.5 * (lo + hi)
        if 20.0 * math.log10(abs(response(t, [mid])[0])) - low < -below_db:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def resonance_peak_db(t, period):
    """max |T| in dB over (0, Nyquist), relative to its low-frequency value."""
    nyquist = 0.5 / period
    low = 20.0 * math.log10(abs(response(t, [1e-3])[0]))
    grid = np.geomspace(1e-2, nyquist * 0.999, 20000)
    return float(np.max(20.0 * np.log10(np.abs(response(t, grid)))) - low)


def margins(l):
    """(gain margin dB, phase margin deg, crossover Hz, phase crossover Hz); None where absent."""
    gm, pm, _sm, wpc, wgc, _wms = control.stability_margins(l)

    def finite(v):
        return None if v is None or not np.isfinite(v) or v != v else float(v)

    gm, pm, wpc, wgc = map(finite, (gm, pm, wpc, wgc))
    return {
        "gain_margin_db": None if gm is None or gm <= 0 else 20.0 * math.log10(gm),
        "phase_margin_deg": pm,
        "crossover_hz": None if wgc is None else wgc / (2.0 * math.pi),
        "phase_crossover_hz": None if wpc is None else wpc / (2.0 * math.pi),
    }


def phase_gap_deg(a, b):
    """|a - b| modulo 360, in (−180, 180]."""
    d = (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0
    return np.abs(d)


def gap(a, b):
    return None if a is None or b is None else abs(a - b)


def compare(report):
    if report.get("input") != "reference":
        raise SystemExit(
            f"reference.py: input {report.get('input')!r}: only reference injection (x/r) is modelled"
        )
    if report.get("controller") != "ct":
        raise SystemExit(
            f"reference.py: controller {report.get('controller')!r}: only CT (a linear loop) is modelled"
        )
    axis = {"x": 0, "y": 1}[report["axis"]]
    gains = report["gains"]
    if "klp" not in gains and isinstance(gains.get("gains"), dict):  # {"kind": "ct", "gains": ...}
        gains = gains["gains"]
    klp, kld = float(gains["klp"][axis]), float(gains["kld"][axis])
    period = float(report["period_s"])
    delay = int(report["delay_cycles"])
    t, l = closed_loop(klp, kld, period, delay)

    freqs = np.asarray(report["frequencies_hz"], dtype=float)
    h = response(t, freqs)
    ref_db = 20.0 * np.log10(np.abs(h))
    ref_deg = unwrapped_deg(h)
    meas_db = np.asarray(report["magnitude_db"], dtype=float)
    meas_deg = np.asarray(report["phase_deg"], dtype=float)
    coh = np.asarray(report["coherence"], dtype=float)
    n = len(freqs)
    for key, v in (("magnitude_db", meas_db), ("phase_deg", meas_deg), ("coherence", coh)):
        if len(v) != n:
            raise SystemExit(f"reference.py: {key} has {len(v)} points, frequencies_hz {n}")
    mask = (freqs >= BAND_HZ[0]) & (freqs <= BAND_HZ[1]) & (coh >= MIN_COHERENCE)
    mag_gap = np.abs(meas_db - ref_db)
    ph_gap = phase_gap_deg(meas_deg, ref_deg)
    # The report's own model against the reference, over every point.
    model_mag_gap = model_ph_gap = None
    if report.get("model_magnitude_db") is not None and report.get("model_phase_deg") is not None:
        model_mag_gap = float(np.max(np.abs(np.asarray(report["model_magnitude_db"]) - ref_db)))
        model_ph_gap = float(np.max(phase_gap_deg(report["model_phase_deg"], ref_deg)))

    ref = margins(l)
    ref["bandwidth_hz"] = bandwidth_hz(t, period)
    # Where |T| is 2 and 4 dB down: a curve within 1 dB of the reference crosses -3 dB between.
    ref["bandwidth_hz_minus_2db"] = bandwidth_hz(t, period, 2.0)
    ref["bandwidth_hz_minus_4db"] = bandwidth_hz(t, period, 4.0)
    ref["resonance_peak_db"] = resonance_peak_db(t, period)
    keys = [
        "bandwidth_hz",
        "resonance_peak_db",
        "gain_margin_db",
        "phase_margin_deg",
        "crossover_hz",
        "phase_crossover_hz",
    ]
    measured = {k: report.get(k) for k in keys}
    model = {k: (report.get("model") or {}).get(k) for k in keys}

    def worst(g):
        if not mask.any():
            return None, None
        i = int(np.argmax(np.where(mask, g, -1.0)))
        return float(g[i]), float(freqs[i])

    max_db, worst_db_hz = worst(mag_gap)
    max_deg, worst_deg_hz = worst(ph_gap)
    return {
        "control_version": control.__version__,
        "axis": report["axis"],
        "klp": klp,
        "kld": kld,
        "period_s": period,
        "delay_cycles": delay,
        "band_hz": list(BAND_HZ),
        "min_coherence": MIN_COHERENCE,
        "compared_points": int(mask.sum()),
        "compared_hz": [float(freqs[mask].min()), float(freqs[mask].max())] if mask.any() else None,
        "max_magnitude_gap_db": max_db,
        "worst_magnitude_hz": worst_db_hz,
        "max_phase_gap_deg": max_deg,
        "worst_phase_hz": worst_deg_hz,
        "model_max_magnitude_gap_db": model_mag_gap,
        "model_max_phase_gap_deg": model_ph_gap,
        "reference": {**ref, "magnitude_db": ref_db.tolist(), "phase_deg": ref_deg.tolist()},
        "measured": measured,
        "model": model,
        "measured_gaps": {k: gap(measured[k], ref[k]) for k in keys},
        "model_gaps": {k: gap(model[k], ref[k]) for k in keys},
    }


def check(what, got, want, tol):
    ok = got is not None and want is not None and abs(got - want) <= tol
    if not ok:
        raise AssertionError(f"{what}: got {got}, want {want} (within {tol})")
    return {"what": what, "got": got, "want": want}


def self_test():
    """python-control and this construction against cases worked out by hand."""
    done = []
    # 1. Continuous L = 4/(s+1)^3: phase -180 deg where 3 atan w = 180 (w = sqrt 3), |L| = 4/8
    #    there, so GM = 20 log10 2; |L| = 1 where (1+w^2)^(3/2) = 4, PM = 180 - 3 atan(w).
    l = control.tf([4.0], [1.0, 3.0, 3.0, 1.0])
    gm, pm, _, wpc, wgc, _ = control.stability_margins(l)
    wc = math.sqrt(4.0 ** (2.0 / 3.0) - 1.0)
    done.append(check("continuous GM [dB]", 20 * math.log10(gm), 20 * math.log10(2.0), 1e-6))
    done.append(check("continuous phase crossover [rad/s]", wpc, math.sqrt(3.0), 1e-6))
    done.append(check("continuous crossover [rad/s]", wgc, wc, 1e-6))
    done.append(check("continuous PM [deg]", pm, 180.0 - 3.0 * math.degrees(math.atan(wc)), 1e-4))

    # 2. The double integrator's zero-order hold: x+ = x + T v + T^2/2 u, v+ = v + T u.
    period = 0.002
    integrator = control.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], np.eye(2), [[0.0], [0.0]])
    d = control.c2d(integrator, period, "zoh")
    err = max(
        np.max(np.abs(d.A - [[1.0, period], [0.0, 1.0]])),
        np.max(np.abs(d.B.ravel() - [period**2 / 2, period])),
    )
    done.append(check("zoh of the double integrator", err, 0.0, 1e-15))

    # 3. The closed loop T (and L = T/(1-T)) against the loop stepped in the time domain: a
    #    sinusoid's steady-state gain and phase at a few frequencies, with and without delay.
    klp, kld = 20000.0, 150.0
    for delay in (0, 2):
        t, l = closed_loop(klp, kld, period, delay)
        for f in (1.0, 20.0, 80.0):
            n = 20000
            k = np.arange(n)
            r = np.sin(2 * math.pi * f * period * k)
            x = v = 0.0
            u_queue = [0.0] * delay
            xs = np.empty(n)
            for i in range(n):
                xs[i] = x
                u_queue.append(klp * (r[i] - x) - kld * v)
                u = u_queue.pop(0)
                x, v = x + period * v + 0.5 * period**2 * u, v + period * u
            tail = slice(n // 2, n)
            basis = np.exp(-2j * math.pi * f * period * k[tail])
            h_sim = np.sum(xs[tail] * basis) / np.sum(r[tail] * basis)
            h = response(t, [f])[0]
            at = f"at {f} Hz, delay {delay}"
            db, db_sim = 20 * math.log10(abs(h)), 20 * math.log10(abs(h_sim))
            done.append(check(f"|T| {at} [dB]", db, db_sim, 1e-3))
            angle = phase_gap_deg(math.degrees(np.angle(h)), math.degrees(np.angle(h_sim)))
            done.append(check(f"angle T - stepped {at} [deg]", float(angle), 0.0, 0.05))
            hl = response(l, [f])[0]
            done.append(check(f"|L - T/(1-T)| {at}", abs(hl - h / (1 - h)), 0.0, 1e-6 * abs(hl)))

    # 4. A discrete integrator one cycle late, L = K T/(z (z - 1)) with K T = 1/2: on the unit
    #    circle its phase is -90 deg - 3θ/2, so -180 deg at θ = π/3 where |L| = K T/(2 sin(θ/2))
    #    = 1/2 (GM 20 log10 2); |L| = 1 where 2 sin(θ/2) = 1/2, PM = 90 deg - 3θ/2.
    k = 0.5 / period
    l = control.tf([k * period], [1.0, -1.0, 0.0], period)
    m = margins(l)
    theta = 2.0 * math.asin(0.25)
    pm = 90.0 - 1.5 * math.degrees(theta)
    done.append(check("discrete PM [deg]", m["phase_margin_deg"], pm, 1e-4))
    wc_hz = theta / (2 * math.pi * period)
    done.append(check("discrete crossover [Hz]", m["crossover_hz"], wc_hz, 1e-4))
    done.append(check("discrete GM [dB]", m["gain_margin_db"], 20 * math.log10(2.0), 1e-4))
    wpc_hz = 1.0 / (6.0 * period)
    done.append(check("discrete phase crossover [Hz]", m["phase_crossover_hz"], wpc_hz, 1e-4))
    return {"control_version": control.__version__, "passed": len(done), "checks": done}


def main(argv):
    if argv == ["--self-test"]:
        print(json.dumps(self_test()))
        return 0
    if len(argv) != 1 or argv[0].startswith("-"):
        print(__doc__, file=sys.stderr)
        return 2
    with open(argv[0]) as f:
        report = json.load(f)
    print(json.dumps(compare(report)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
