//! `trident identify --dynamics`: the asymmetric plant's per-chain base parameters, a
//! description `serve --robot` loads, a recording from another simulator (written in numpy, a
//! different integrator, no delay) fitted as well, the fit checked against numpy's least
//! squares, and bad input refused with nothing written.

use std::path::Path;
use std::process::Stdio;

use trident_tests::serve::ServerProcess;
use trident_tests::{python, trident_bad_input, trident_json, trident_line_ok};

/// The 13 base values of a report's `chains`/`mu_kg`/`joints` (or of its `true`), in the
/// order alpha 1..3, beta 1..3, mu, Coulomb 1..3, viscous 1..3.
fn base(set: &serde_json::Value) -> Vec<f64> {
    let chains = set["chains"].as_array().expect("chains");
    let joints = set["joints"].as_array().expect("joints");
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k}: {v}"));
    let mut out: Vec<f64> = chains.iter().map(|c| f(c, "alpha_kg_m2")).collect();
    out.extend(chains.iter().map(|c| f(c, "beta_kg_m2")));
    out.push(f(set, "mu_kg"));
    out.extend(joints.iter().map(|j| f(j, "coulomb_nm")));
    out.extend(joints.iter().map(|j| f(j, "viscous_nm_s_per_rad")));
    out
}

/// Within 2 % of `truth` (the small betas within `beta_share`).
fn assert_close(fitted: &[f64], truth: &[f64], beta_share: f64, what: &str) {
    for (k, (f, t)) in fitted.iter().zip(truth).enumerate() {
        let allowed = if (3..6).contains(&k) {
            beta_share
        } else {
            0.02
        };
        assert!(
            (f / t - 1.0).abs() < allowed,
            "{what}: base parameter {k} is {f}, the truth {t}"
        );
    }
}

#[test]
fn identify_dynamics_finds_the_asymmetric_plants_chains_and_serve_loads_what_it_writes() {
    let dir = tempfile::tempdir().unwrap();
    let report = trident_json(
        dir.path(),
        "identify --dynamics --plant asymmetric --json --out identified.toml",
    );
    for key in [
        "mu_kg",
        "mu_stderr_kg",
        "end_effector_mass_kg",
        "condition_number",
        "residual_rms_nm",
        "validation_relative_rms",
        "samples",
    ] {
        assert!(report[key].is_number(), "{key}: {report}");
    }
    let chain = &report["chains"][2];
    for key in [
        "alpha_kg_m2",
        "alpha_stderr_kg_m2",
        "beta_kg_m2",
        "beta_stderr_kg_m2",
        "a1_kg_m2",
        "a2_kg_m2",
        "a3_kg_m2",
    ] {
        assert!(chain[key].is_number(), "{key}: {chain}");
    }
    let joint = &report["joints"][1];
    for key in [
        "coulomb_nm",
        "coulomb_stderr_nm",
        "viscous_nm_s_per_rad",
        "viscous_stderr_nm_s_per_rad",
    ] {
        assert!(joint[key].is_number(), "{key}: {joint}");
    }
    assert_eq!(report["identifiable"].as_array().unwrap().len(), 13);
    assert!(report["active_constraints"].is_array());
    assert_close(
        &base(&report),
        &base(&report["true"]),
        0.03,
        "plant:asymmetric",
    );
    assert!(report["validation_relative_rms"].as_f64().unwrap() < 0.05);
    // The chains differ as the plant's do: chain 1's rotor is heavier than chain 2's.
    let alpha = |i: usize| report["chains"][i]["alpha_kg_m2"].as_f64().unwrap();
    assert!(alpha(0) > alpha(2) && alpha(2) > alpha(1), "{report}");

    // The description loads, and serve controls with its identified chains.
    let text = std::fs::read_to_string(dir.path().join("identified.toml")).unwrap();
    assert!(
        text.contains("a3 (not identifiable)") || text.contains("Assumed"),
        "{text}"
    );
    let mut server = ServerProcess::start_with(
        dir.path(),
        &["--robot", "identified.toml", "--plant", "asymmetric"],
        Stdio::inherit(),
    );
    let (status, body) = server.http("GET", "/api/robot", None, None);
    assert_eq!(status, 200, "{body}");
    let robot: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(robot["name"], "trident-paper-identified", "{robot}");
    let a1 = robot["chains"][0]["a1_kg_m2"]
        .as_f64()
        .expect("a1 of chain 1");
    assert!((a1 - report["chains"][0]["a1_kg_m2"].as_f64().unwrap()).abs() < 1e-12);
    server.terminate();

    // The human report names the truth and the change from the nominal.
    let text = trident_line_ok(dir.path(), "identify --dynamics --plant asymmetric");
    assert!(
        text.contains("alpha_1") && text.contains("nominal") && text.contains("true"),
        "{text}"
    );
}

fn run_python(dir: &Path, args: &[&str]) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("identify/other_simulator.py");
    let out = std::process::Command::new(python())
        .arg(&script)
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "the other simulator needs Python with numpy ({}; ./scripts/test installs it into \
                 the rerun venv, or set TRIDENT_PYTHON): {e}",
                python()
            )
        });
    assert!(
        out.status.success(),
        "other_simulator.py {args:?} failed (it needs numpy: ./scripts/test installs it): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn a_recording_from_another_simulator_fits_as_well_and_numpy_solves_the_same_equations() {
    let dir = tempfile::tempdir().unwrap();
    let written = trident_line_ok(
        dir.path(),
        "identify --dynamics --excitation-out excitation.csv",
    );
    assert!(written.contains("condition number"), "{written}");
    // The JSON form is a trajectory body that the API accepts.
    trident_line_ok(
        dir.path(),
        "identify --dynamics --excitation-out excitation.json",
    );
    let body: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("excitation.json")).unwrap())
            .unwrap();
    assert_eq!(body["kind"], "fourier", "{body}");

    run_python(dir.path(), &["simulate", "excitation.csv", "other.csv"]);
    let truth: Vec<f64> = serde_json::from_str(&run_python(dir.path(), &["truth"])).unwrap();
    let report = trident_json(
        dir.path(),
        "identify --dynamics --run other.csv --json --regressor-out rows.csv",
    );
    assert_eq!(report["delay_cycles"], 0, "no delay in the other simulator");
    // The betas (about -0.005 kg·m², 4 % of alpha) come within 4 % here (3 % on our own
    // plant): a bias that grows with the excitation's speed, from the filtering of a
    // zero-order-held torque; the rest within 2 % as on our plant.
    assert_close(&base(&report), &truth, 0.05, "the other simulator");

    // numpy's least squares on the same equations: the same parameters (no constraint is
    // active here) and standard errors of the same size.
    assert_eq!(report["active_constraints"].as_array().unwrap().len(), 0);
    let numpy: serde_json::Value =
        serde_json::from_str(&run_python(dir.path(), &["lstsq", "rows.csv"])).unwrap();
    assert_eq!(numpy["rank"], 13);
    let theta: Vec<f64> = numpy["theta"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (k, (ours, theirs)) in base(&report).iter().zip(&theta).enumerate() {
        assert!(
            (ours - theirs).abs() <= 1e-6 * theirs.abs().max(1e-3),
            "parameter {k}: ours {ours}, numpy {theirs}"
        );
    }
    let ours = report["chains"][0]["alpha_stderr_kg_m2"].as_f64().unwrap();
    let theirs = numpy["stderr"][0].as_f64().unwrap();
    assert!(
        ours >= theirs * 0.99 && ours < 2.0 * theirs,
        "standard error of alpha_1: ours {ours}, numpy {theirs}"
    );
}

/// `rows` of a CSV in the documented layout: constant speed along one line (nothing about the
/// inertia is excited), with joint angles from `robot` shifted by `base_shift_m` on chain 1.
fn line_csv(dir: &Path, name: &str, base_shift_m: f64, nan_row: Option<usize>) {
    let mut text = String::from("t,x,y,tau1,tau2,tau3,qa1,qa2,qa3\n");
    let [ax, ay] = [0.0 + base_shift_m, 0.25];
    for k in 0..3000 {
        let t = k as f64 * 0.002;
        let (x, y) = (0.25 + 0.01 * t, 0.25);
        // Chain 1's active angle by the inverse kinematics (equal links 0.244 m, mode +1).
        let (dx, dy) = (x - ax, y - ay);
        let rho = (dx * dx + dy * dy).sqrt();
        let qa1 = dy.atan2(dx) + (rho / (2.0 * 0.244)).acos();
        let y_cell = if Some(k) == nan_row {
            "NaN".to_string()
        } else {
            y.to_string()
        };
        text.push_str(&format!("{t},{x},{y_cell},0.5,0.5,0.5,{qa1},,\n"));
    }
    std::fs::write(dir.join(name), text).unwrap();
}

#[test]
fn too_little_excitation_another_robot_and_a_non_finite_row_are_refused_writing_nothing() {
    let dir = tempfile::tempdir().unwrap();
    // A line at constant speed: no acceleration, nothing determines the inertia.
    line_csv(dir.path(), "line.csv", 0.0, None);
    let o = trident_bad_input(
        dir.path(),
        "identify --dynamics --run line.csv --out out.toml",
        "cannot be identified",
    );
    assert!(o.stderr.contains("condition number"), "{}", o.stderr);
    assert!(
        o.stderr.contains("mu") || o.stderr.contains("alpha"),
        "{}",
        o.stderr
    );
    assert!(
        !dir.path().join("out.toml").exists(),
        "nothing half-written"
    );
    // Recorded on a robot whose first base sits 2 cm further right.
    line_csv(dir.path(), "other-robot.csv", 0.02, None);
    trident_bad_input(
        dir.path(),
        "identify --dynamics --run other-robot.csv --out out.toml",
        "geometry differs",
    );
    line_csv(dir.path(), "nan.csv", 0.0, Some(1234));
    trident_bad_input(
        dir.path(),
        "identify --dynamics --run nan.csv --out out.toml",
        "row 1234",
    );
    assert!(
        !dir.path().join("out.toml").exists(),
        "nothing half-written"
    );
}
