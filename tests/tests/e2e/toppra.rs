//! `trident program time --timing time_optimal` against an independent reference, PyPI toppra
//! (`tests/program/reference.py`: toppra's reachability-based time-optimal parametrization
//! through a Python copy of Trident's model, under the same limits). First `trident program
//! model` must agree with that copy (1e-9) at random states, so a wrong copy fails before any
//! time is compared; then, on a line, circles of three radii and a filleted square, at the robot's
//! torque limit and at one low enough that the torque binds on most of the path: the duration
//! within 2 % of toppra's, and no torque of trident's trajectory (re-evaluated by the Python
//! model row by row) past the limit by more than 1 %.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};

use trident_tests::{toppra_reference, trident_bin};

/// The tolerances.
const MAX_DURATION_GAP: f64 = 0.02;
const MAX_TORQUE_OVERSHOOT: f64 = 0.01;
/// The low torque limit [N·m] and the share of each path on which the torque must then bind
/// (toppra's solution; it is about 100 % for every test path).
const LOW_TORQUE_NM: f64 = 6.0;
const MIN_TORQUE_BINDING_SHARE: f64 = 0.8;

fn shipped_robot() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/robots/default.toml")
}

fn f(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} should be a number: {v}"))
}

/// `reference.py check-model` against the binary on `robot`: the Python model agrees.
fn check_model(robot: &Path) {
    let out = toppra_reference(&[
        OsStr::new("check-model"),
        OsStr::new("--trident"),
        trident_bin().as_os_str(),
        OsStr::new("--robot"),
        robot.as_os_str(),
    ]);
    assert!(
        out["states"].as_u64().unwrap() >= 200,
        "too few states: {out}"
    );
    assert!(f(&out, "worst_excess") <= 1.0, "{out}");
}

#[test]
fn the_python_copy_of_the_model_passes_its_self_test() {
    let out = toppra_reference(&[OsStr::new("self-test")]);
    assert_eq!(out["paths"].as_array().unwrap().len(), 5, "{out}");
}

/// The shipped robot (with its friction) and an identified one (per-chain base parameters, an
/// end-effector mass of its own, per-joint friction): `trident program model` is the Python
/// copy's model.
#[test]
fn program_model_agrees_with_the_python_model() {
    check_model(&shipped_robot());
    let dir = tempfile::tempdir().unwrap();
    let shipped = std::fs::read_to_string(shipped_robot()).unwrap();
    let mut chains = [
        "a1_kg_m2 = 0.131\na2_kg_m2 = 0.0093\na3_kg_m2 = 0.0127",
        "a1_kg_m2 = 0.118\na2_kg_m2 = 0.0085\na3_kg_m2 = 0.0141",
        "a1_kg_m2 = 0.125\na2_kg_m2 = 0.0090\na3_kg_m2 = 0.0133",
    ]
    .into_iter();
    let mut identified = String::new();
    for line in shipped.lines() {
        identified.push_str(line);
        identified.push('\n');
        if line.starts_with("working_mode") {
            identified.push_str(chains.next().expect("three chains"));
            identified.push('\n');
        }
    }
    assert!(
        chains.next().is_none(),
        "the shipped robot has three chains"
    );
    let identified = identified
        .replace("home_m =", "end_effector_mass_kg = 0.55\nhome_m =")
        .replace("coulomb_nm = 1.0", "coulomb_nm = [0.8, 1.1, 1.3]")
        .replace(
            "viscous_nm_s_per_rad = 1.0",
            "viscous_nm_s_per_rad = [0.9, 1.2, 0.7]",
        );
    assert!(
        identified.contains("coulomb_nm = [") && identified.contains("viscous_nm_s_per_rad = [")
    );
    let robot = dir.path().join("identified.toml");
    std::fs::write(&robot, identified).unwrap();
    check_model(&robot);
}

#[test]
fn time_optimal_timing_takes_toppras_time_within_the_torque_limit() {
    let dir = tempfile::tempdir().unwrap();
    // The comparison's robot: the shipped one without friction (the reference writes it).
    let frictionless = dir.path().join("frictionless.toml");
    let shipped = std::fs::read_to_string(shipped_robot()).unwrap();
    std::fs::write(
        &frictionless,
        shipped
            .replace("coulomb_nm = 1.0", "coulomb_nm = 0.0")
            .replace("viscous_nm_s_per_rad = 1.0", "viscous_nm_s_per_rad = 0.0"),
    )
    .unwrap();
    // The model first: a wrong Python copy fails here, before any time is compared.
    check_model(&frictionless);

    let workdir = dir.path().join("compare");
    let out = toppra_reference(&[
        OsStr::new("compare"),
        OsStr::new("--trident"),
        trident_bin().as_os_str(),
        OsStr::new("--robot"),
        frictionless.as_os_str(),
        OsStr::new("--workdir"),
        workdir.as_os_str(),
        OsStr::new("--torque-nm"),
        OsStr::new("30"),
        OsStr::new("--torque-nm"),
        OsStr::new(&LOW_TORQUE_NM.to_string()),
    ]);
    let rows = out["rows"].as_array().expect("rows");
    println!(
        "{:<28} {:>9} {:>10} {:>10} {:>8} {:>11}  binding in toppra's solution (share of the path)",
        "path", "limit N·m", "trident s", "toppra s", "diff %", "peak/limit"
    );
    for row in rows {
        let binding: Vec<String> = row["binding_share"]
            .as_object()
            .unwrap()
            .iter()
            .filter(|(_, v)| v.as_f64().unwrap() >= 0.005)
            .map(|(k, v)| format!("{k} {:.0} %", 100.0 * v.as_f64().unwrap()))
            .collect();
        println!(
            "{:<28} {:>9} {:>10.4} {:>10.4} {:>+8.2} {:>11.4}  {}",
            row["path"].as_str().unwrap(),
            f(row, "torque_nm"),
            f(row, "trident_s"),
            f(row, "toppra_s"),
            100.0 * f(row, "difference"),
            f(row, "peak_over_limit"),
            binding.join(", ")
        );
    }
    assert_eq!(rows.len(), 10, "five paths at two torque limits: {out}");
    assert!(
        out["failures"].as_array().unwrap().is_empty(),
        "{}",
        out["failures"]
    );
    for row in rows {
        let what = format!("{} at {} N·m", row["path"], row["torque_nm"]);
        let gap = f(row, "difference").abs();
        assert!(
            gap <= MAX_DURATION_GAP,
            "{what}: trident {} s, toppra {} s",
            row["trident_s"],
            row["toppra_s"]
        );
        assert!(
            f(row, "peak_over_limit") <= 1.0 + MAX_TORQUE_OVERSHOOT,
            "{what}: peak torque {} N·m",
            row["peak_torque_nm"]
        );
        if f(row, "torque_nm") == LOW_TORQUE_NM {
            let share = f(&row["binding_share"], "torque");
            assert!(
                share >= MIN_TORQUE_BINDING_SHARE,
                "{what}: the torque binds on only {:.0} % of the path in toppra's solution, so the \
                 low limit does not test the torque constraint",
                100.0 * share
            );
        }
    }
}
