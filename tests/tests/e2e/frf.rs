//! `trident frf`: the measured frequency response of CT on the ideal plant (reference
//! injection) against an independent reference, python-control's discrete closed loop
//! (`tests/frf/reference.py`: the double integrator's zero-order hold at the period, the loop's
//! delay, the state feedback): within 1 dB and 5° from 0.5 to 50 Hz wherever the coherence is at
//! least 0.95, the margins within 0.5 dB and 2°; its CSV and PNG; a request past the torque
//! limit refused.

use std::path::Path;

use trident_tests::{Table, frf_reference, trident_bad_input, trident_json};

/// The command's common part: CT (the paper's gains, the default) on the ideal plant.
const CT_IDEAL: &str = "frf --plant ideal --controller ct --input reference";

/// The issue's tolerances on T and on the margins.
const MAX_DB: f64 = 1.0;
const MAX_DEG: f64 = 5.0;
const MARGIN_DB: f64 = 0.5;
const MARGIN_DEG: f64 = 2.0;
/// The crossover frequencies (not in the issue): a phase 2° off moves the phase crossover
/// (about 63 Hz, where ∠L falls some 0.7°/Hz) by about 3 Hz.
const CROSSOVER_SHARE: f64 = 0.05;

fn f(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} should be a number: {}", v[key]))
}

fn floats(v: &serde_json::Value, key: &str) -> Vec<f64> {
    v[key]
        .as_array()
        .unwrap_or_else(|| panic!("{key} should be an array"))
        .iter()
        .map(|x| {
            x.as_f64()
                .unwrap_or_else(|| panic!("{key}: {x} is not a number"))
        })
        .collect()
}

/// Run `trident CT_IDEAL extra --json` in `dir`, check the report's shape, write it to
/// `name` and compare it with the reference.
fn measure(
    dir: &Path,
    extra: &str,
    axis: &str,
    name: &str,
) -> (serde_json::Value, serde_json::Value) {
    let report = trident_json(dir, &format!("{CT_IDEAL} --axis {axis} --json {extra}"));
    assert_eq!(report["input"], "reference", "{report}");
    assert_eq!(report["axis"], axis, "{report}");
    assert_eq!(report["controller"], "ct", "{report}");
    assert_eq!(report["delay_cycles"], 0, "no delay on the ideal plant");
    assert!((f(&report, "period_s") - 0.002).abs() < 1e-12, "{report}");
    assert_eq!(report["gains"]["kind"], "ct", "{report}");
    for (key, value) in [("klp", 20000.0), ("kld", 150.0)] {
        let gains = floats(&report["gains"]["gains"], key);
        assert_eq!(gains, [value; 2], "the paper's CT gains by default");
    }
    let freqs = floats(&report, "frequencies_hz");
    assert!(freqs.len() >= 20, "{} frequencies", freqs.len());
    assert!(
        freqs.windows(2).all(|w| w[0] < w[1]),
        "ascending: {freqs:?}"
    );
    for key in [
        "magnitude_db",
        "phase_deg",
        "coherence",
        "model_magnitude_db",
        "model_phase_deg",
    ] {
        assert_eq!(floats(&report, key).len(), freqs.len(), "{key}");
    }
    assert!(
        floats(&report, "coherence")
            .iter()
            .all(|c| (0.0..=1.0 + 1e-9).contains(c)),
        "coherence within [0, 1]"
    );
    let path = dir.join(name);
    std::fs::write(&path, report.to_string()).unwrap();
    let reference = frf_reference(&[path.as_os_str()]);
    (report, reference)
}

/// T within the issue's tolerances of the reference over 0.5-50 Hz (measured and the
/// report's own model), at enough points to cover the band; the bandwidth and the peak
/// as a curve within 1 dB has them.
fn assert_t_agrees(reference: &serde_json::Value, what: &str) {
    let points = reference["compared_points"].as_u64().unwrap();
    assert!(
        points >= 20,
        "{what}: only {points} points with coherence ≥ 0.95: {reference}"
    );
    let band = floats(reference, "compared_hz");
    assert!(
        band[0] <= 1.0 && band[1] >= 40.0,
        "{what}: the compared points span only {band:?} Hz"
    );
    let db = f(reference, "max_magnitude_gap_db");
    let deg = f(reference, "max_phase_gap_deg");
    assert!(
        db <= MAX_DB,
        "{what}: |T| is {db} dB off the reference at {} Hz",
        reference["worst_magnitude_hz"]
    );
    assert!(
        deg <= MAX_DEG,
        "{what}: ∠T is {deg}° off the reference at {} Hz",
        reference["worst_phase_hz"]
    );
    assert!(
        f(reference, "model_max_magnitude_gap_db") <= MAX_DB,
        "{what}: the report's model: {reference}"
    );
    assert!(
        f(reference, "model_max_phase_gap_deg") <= MAX_DEG,
        "{what}: the report's model: {reference}"
    );

    let r = &reference["reference"];
    for side in ["measured", "model"] {
        let bw = f(&reference[side], "bandwidth_hz");
        let (lo, hi) = (
            f(r, "bandwidth_hz_minus_2db"),
            f(r, "bandwidth_hz_minus_4db"),
        );
        assert!(
            (lo..=hi).contains(&bw),
            "{what}: the {side} bandwidth {bw} Hz is not where a curve within 1 dB crosses -3 dB \
             ({lo}-{hi} Hz; the reference {} Hz)",
            r["bandwidth_hz"]
        );
        let peak = f(&reference[side], "resonance_peak_db");
        assert!(
            (peak - f(r, "resonance_peak_db")).abs() <= MAX_DB,
            "{what}: the {side} resonance peak {peak} dB, the reference {} dB",
            r["resonance_peak_db"]
        );
    }
}

#[test]
fn the_reference_passes_its_self_test() {
    let out = frf_reference(&[std::ffi::OsStr::new("--self-test")]);
    assert!(out["passed"].as_u64().unwrap() >= 20, "{out}");
}

#[test]
fn ct_on_the_ideal_plant_measures_python_controls_closed_loop_on_x() {
    let dir = tempfile::tempdir().unwrap();
    let (_, reference) = measure(dir.path(), "", "x", "x.json");
    assert_t_agrees(&reference, "x");
}

#[test]
fn ct_on_the_ideal_plant_measures_python_controls_closed_loop_on_y() {
    let dir = tempfile::tempdir().unwrap();
    let (_, reference) = measure(dir.path(), "", "y", "y.json");
    assert_t_agrees(&reference, "y");
}

/// The margins of L = T/(1 − T), measured and the report's model, within the issue's 0.5 dB
/// and 2° of the reference's, the crossover frequencies within [`CROSSOVER_SHARE`].
fn assert_margins_agree(reference: &serde_json::Value, what: &str) {
    let r = &reference["reference"];
    assert!(
        f(r, "phase_crossover_hz") < 100.0,
        "{what}: the reference's phase crossover should be within the band: {r}"
    );
    for side in ["measured", "model"] {
        let gaps = &reference[&format!("{side}_gaps")];
        let at = &reference[side];
        for (key, tolerance) in [
            ("gain_margin_db", MARGIN_DB),
            ("phase_margin_deg", MARGIN_DEG),
        ] {
            let gap = gaps[key].as_f64().unwrap_or_else(|| {
                panic!(
                    "{what}: {side} {key} is {} (the reference {})",
                    at[key], r[key]
                )
            });
            assert!(
                gap <= tolerance,
                "{what}: {side} {key} {} is {gap} off the reference {}",
                at[key],
                r[key]
            );
        }
        for key in ["crossover_hz", "phase_crossover_hz"] {
            let (got, want) = (f(at, key), f(r, key));
            assert!(
                (got / want - 1.0).abs() <= CROSSOVER_SHARE,
                "{what}: {side} {key} {got} Hz, the reference {want} Hz"
            );
        }
    }
}

/// The phase crossover (about 63 Hz for the paper's gains at 2 ms) lies past the default 50 Hz:
/// measured to 100 Hz, at 1 mm (the friction reversing inside the hold costs less there: at the
/// default 0.5 mm the gain margin lands within about 0.4 dB, too near the 0.5 dB asked for).
#[test]
fn the_margins_of_ct_on_the_ideal_plant_are_python_controls() {
    let dir = tempfile::tempdir().unwrap();
    let (_, reference) = measure(
        dir.path(),
        "--f-max 100 --amplitude 0.001",
        "x",
        "margins.json",
    );
    assert_t_agrees(&reference, "x to 100 Hz");
    assert_margins_agree(&reference, "x to 100 Hz");
}

/// The shipped robot with its active joints' friction set to zero (the ideal plant follows the
/// model: no friction in either). The shipped friction's smooth sign (1 N·m over 0.01 rad/s) is
/// far stiffer, within one period, than the joints' inertia: CT's compensation, computed at the
/// cycle's start and held, leaves an amplitude-dependent damping inside the period that the
/// double integrator does not have. Without it, the loop is the reference's exactly: this
/// checks the measurement alone.
#[test]
fn without_friction_the_ideal_plant_measures_python_controls_closed_loop_and_margins() {
    let dir = tempfile::tempdir().unwrap();
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/robots/default.toml");
    let text = std::fs::read_to_string(&shipped).unwrap();
    let mut replaced = 0;
    let text: String = text
        .lines()
        .map(|line| {
            if line.starts_with("coulomb_nm =") || line.starts_with("viscous_nm_s_per_rad =") {
                replaced += 1;
                format!("{} = 0.0\n", line.split(" =").next().unwrap())
            } else {
                format!("{line}\n")
            }
        })
        .collect();
    assert_eq!(replaced, 2, "the shipped robot's friction keys: {text}");
    std::fs::write(dir.path().join("frictionless.toml"), text).unwrap();
    let (report, reference) = measure(
        dir.path(),
        "--robot frictionless.toml --f-max 100",
        "x",
        "frictionless.json",
    );
    assert_t_agrees(&reference, "without friction");
    assert_margins_agree(&reference, "without friction");
    // The comparison can fail: the same measurement against a loop one cycle late.
    let mut late = report.clone();
    late["delay_cycles"] = 1.into();
    let path = dir.path().join("late.json");
    std::fs::write(&path, late.to_string()).unwrap();
    let wrong = frf_reference(&[path.as_os_str()]);
    assert!(
        f(&wrong, "max_phase_gap_deg") > MAX_DEG,
        "a loop one cycle late should be told apart: {wrong}"
    );
}

#[test]
fn frf_writes_a_csv_of_its_points_and_a_png() {
    let dir = tempfile::tempdir().unwrap();
    let report = trident_json(
        dir.path(),
        &format!("{CT_IDEAL} --axis x --json --csv frf.csv --png frf.png"),
    );
    let table = Table::read(&dir.path().join("frf.csv"));
    assert_eq!(
        table.header,
        [
            "f_hz",
            "magnitude_db",
            "phase_deg",
            "coherence",
            "low_coherence",
            "model_magnitude_db",
            "model_phase_deg"
        ],
        "the CSV's header"
    );
    for (column, key) in [
        ("f_hz", "frequencies_hz"),
        ("magnitude_db", "magnitude_db"),
        ("phase_deg", "phase_deg"),
        ("coherence", "coherence"),
        ("model_magnitude_db", "model_magnitude_db"),
        ("model_phase_deg", "model_phase_deg"),
    ] {
        let (csv, json) = (table.column(column), floats(&report, key));
        assert_eq!(csv.len(), json.len(), "{column}: one row per point");
        for (a, b) in csv.iter().zip(&json) {
            assert!(
                (a - b).abs() <= 1e-6 * b.abs().max(1.0),
                "{column}: the CSV has {a}, the JSON {b}"
            );
        }
    }
    // The low-coherence mark is the coherence below the report's threshold.
    let threshold = f(&report, "coherence_threshold");
    for (mark, c) in table
        .column("low_coherence")
        .iter()
        .zip(table.column("coherence"))
    {
        assert_eq!(*mark, f64::from(u8::from(c < threshold)), "coherence {c}");
    }
    let png = std::fs::read(dir.path().join("frf.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "frf.png is no PNG");
    assert_eq!(&png[12..16], b"IHDR");
    let width = u32::from_be_bytes(png[16..20].try_into().unwrap());
    let height = u32::from_be_bytes(png[20..24].try_into().unwrap());
    assert!(width >= 200 && height >= 200, "{width}×{height}");
    assert!(
        png.len() > 10_000,
        "a plot, not a blank: {} bytes",
        png.len()
    );
}

#[test]
fn a_request_past_the_torque_limit_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    // 5 mm (the default 0.3 mm): about 50 N·m at 50 Hz, past the 30 N·m limit.
    trident_bad_input(
        dir.path(),
        &format!("{CT_IDEAL} --axis x --json --amplitude 0.005 --csv frf.csv --png frf.png"),
        "torque limit",
    );
    for name in ["frf.csv", "frf.png"] {
        assert!(!dir.path().join(name).exists(), "{name}: nothing written");
    }
}

/// Poll `GET /api/jobs/{id}` until it has ended; the job.
fn wait_for_job(
    server: &trident_tests::serve::ServerProcess,
    id: &str,
    max: std::time::Duration,
) -> serde_json::Value {
    let started = std::time::Instant::now();
    loop {
        let (status, body) = server.http("GET", &format!("/api/jobs/{id}"), None, None);
        assert_eq!(status, 200, "{body}");
        let job = trident_tests::json(&body);
        if !matches!(job["state"].as_str(), Some("queued" | "running")) {
            return job;
        }
        assert!(
            started.elapsed() < max,
            "job {id} not done within {max:?}: {job}"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

/// `POST /api/frf` on a live server (CT on the ideal plant): a job whose report python-control
/// confirms, listed by `GET /api/frf`; a request past a limit refused before anything moves,
/// saying which; a stop ends a running measurement at once, cancelled, the robot holding.
#[test]
fn a_live_frf_job_measures_python_controls_closed_loop_and_a_stop_ends_one() {
    use trident_tests::json;
    use trident_tests::serve::ServerProcess;
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("ct.toml"),
        "controller = \"ct\"\nplant = \"ideal\"\n",
    )
    .unwrap();
    let server = ServerProcess::start_with(
        dir.path(),
        &["--config", "ct.toml"],
        std::process::Stdio::inherit(),
    );
    let (status, body) = server.http("POST", "/api/lease", None, Some("{}"));
    assert_eq!(status, 200, "{body}");
    let lease = json(&body)["lease_id"].as_str().unwrap().to_string();
    // Not enabled yet: refused.
    let request = r#"{"input":"reference","axis":"x","f_min_hz":1,"f_max_hz":40,"duration_s":10,"averages":2}"#;
    let (status, body) = server.http("POST", "/api/frf", Some(&lease), Some(request));
    assert_eq!(status, 409, "{body}");
    assert_eq!(json(&body)["error"]["code"], "not_enabled", "{body}");
    let (status, body) = server.http("POST", "/api/motion/enable", Some(&lease), None);
    assert_eq!(status, 200, "{body}");
    std::thread::sleep(std::time::Duration::from_millis(300));
    // Past the torque limit: refused, naming it, and nothing moves.
    let (status, body) = server.http(
        "POST",
        "/api/frf",
        Some(&lease),
        Some(r#"{"input":"reference","axis":"x","amplitude":0.005}"#),
    );
    assert_eq!(status, 422, "{body}");
    let refusal = json(&body);
    assert_eq!(refusal["error"]["code"], "invalid_frf", "{body}");
    assert!(
        refusal["error"]["message"]
            .as_str()
            .unwrap()
            .contains("torque limit"),
        "{body}"
    );
    assert_eq!(server.state()["mode"], "enabled");
    // A 20 s measurement.
    let (status, body) = server.http("POST", "/api/frf", Some(&lease), Some(request));
    assert_eq!(status, 202, "{body}");
    let id = json(&body)["id"].as_str().unwrap().to_string();
    let job = wait_for_job(&server, &id, std::time::Duration::from_secs(90));
    assert_eq!(job["state"], "done", "{job}");
    let report = &job["result"];
    assert_eq!(report["id"], id.as_str(), "{report}");
    assert_eq!(report["controller"], "ct", "{report}");
    assert_eq!(report["delay_cycles"], 0, "{report}");
    assert!(report["gains_version"].as_u64().unwrap() >= 1, "{report}");
    let cycles = report["cycles"].as_u64().unwrap();
    assert!(
        (9990..=10010).contains(&cycles),
        "{cycles} cycles for 20 s at 2 ms"
    );
    let path = dir.path().join("live.json");
    std::fs::write(&path, report.to_string()).unwrap();
    let reference = frf_reference(&[path.as_os_str()]);
    let points = reference["compared_points"].as_u64().unwrap();
    assert!(points >= 15, "only {points} coherent points: {reference}");
    assert!(
        f(&reference, "max_magnitude_gap_db") <= MAX_DB
            && f(&reference, "max_phase_gap_deg") <= MAX_DEG,
        "the live measurement is off python-control's loop: {reference}"
    );
    let (status, body) = server.http("GET", "/api/frf", None, None);
    assert_eq!(status, 200, "{body}");
    let listed = json(&body);
    assert_eq!(listed["measurements"][0]["id"], id.as_str(), "{listed}");
    // A force injection, stopped a second in: cancelled at once, the robot holding.
    let (status, body) = server.http(
        "POST",
        "/api/frf",
        Some(&lease),
        Some(r#"{"input":"force","axis":"y","duration_s":10,"averages":1,"f_min_hz":1}"#),
    );
    assert_eq!(status, 202, "{body}");
    let id = json(&body)["id"].as_str().unwrap().to_string();
    let started = std::time::Instant::now();
    while server.state()["mode"] != "running" {
        assert!(
            started.elapsed() < std::time::Duration::from_secs(10),
            "never running"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::thread::sleep(std::time::Duration::from_secs(1));
    let (status, body) = server.http("POST", "/api/motion/stop", Some(&lease), None);
    assert_eq!(status, 200, "{body}");
    let job = wait_for_job(&server, &id, std::time::Duration::from_secs(5));
    assert_eq!(job["state"], "cancelled", "{job}");
    let started = std::time::Instant::now();
    while server.state()["mode"] != "enabled" {
        assert!(
            started.elapsed() < std::time::Duration::from_secs(3),
            "not holding"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}
