//! `trident` on a real EtherCAT bus of virtual Ethernet (issue 15): the master in the server,
//! real frames on a veth pair whose far end sits in a network namespace of the test's own, and
//! there the simulated segment of three CiA 402 drives with the robot's plant behind them
//! (`tests/ecat-sim`). Needs root (namespace, veth, raw sockets): the test fails saying so.
//!
//! The segment's drives are mounted as a real rig's might be — out of joint order on the bus,
//! one turning the other way, offsets at zero count — and the server's `[drive]` table says so,
//! finding one axis by its identity.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use trident_ecat_sim::{Link, RunningSegment, SegmentConfig, ServoConfig, State402};
use trident_tests::json;
use trident_tests::serve::{
    PAPER_CIRCLE, ServerProcess, metric, start_circle, wait_for_complete_run,
};

/// Bus order → joint, direction, zero offset of the simulated rig.
const MOUNTING: [(usize, f64, f64); 3] = [(2, 1.0, 0.5), (0, -1.0, 1.0), (1, 1.0, -0.25)];

fn segment_config() -> SegmentConfig {
    let mut config = SegmentConfig::robot("paper").unwrap();
    config.servos = MOUNTING
        .iter()
        .map(|&(joint, direction, zero)| ServoConfig {
            direction,
            zero_offset_rad: zero,
            ..ServoConfig::robot_axis(joint)
        })
        .collect();
    config
}

/// The `[drive]` table for the rig on `interface`: axis 0 (joint 0) found by its identity, the
/// others by position; frames time out after `frame_timeout_s`, the drives' watchdog is short.
/// The loop and the master's TX/RX thread run under SCHED_FIFO by default, as on a real rig
/// (granted to root, which these tests need anyway), so that the test's other processes do not
/// stall the exchange while a plant moves on in real time behind the bus.
fn drive_table(interface: &str, frame_timeout_s: f64) -> String {
    format!(
        r#"[drive]
kind = "ethercat"
interface = "{interface}"
frame_timeout_s = {frame_timeout_s}
watchdog_s = 0.05
# The segment is simulated by this test process beside the other tests (a tuning among them):
# a bring-up on a loaded machine may miss a short frame timeout a few times.
startup_attempts = 10

[[drive.axes]]
joint = 0
identity = {{ vendor_id = 0x0E51, product_code = 0x0402, serial = 1 }}
direction = -1
zero_offset_rad = 1.0

[[drive.axes]]
joint = 1
position = 2
zero_offset_rad = -0.25

[[drive.axes]]
joint = 2
position = 0
zero_offset_rad = 0.5
"#
    )
}

struct Rig {
    link: Link,
    segment: RunningSegment,
    dir: tempfile::TempDir,
}

/// A rig whose master waits `frame_timeout_s` for a frame: generous (20 ms) where a loaded VM
/// must not lose one, two periods where lost frames are the point (three in a row then make the
/// communication fault within the loop's 20 ms feedback watchdog).
fn rig_with(frame_timeout_s: f64) -> Rig {
    rig_of(segment_config(), |interface| {
        drive_table(interface, frame_timeout_s)
    })
}

/// A rig of `segment` with the `[drive]` table `table` writes for the master's interface.
fn rig_of(segment: SegmentConfig, table: impl Fn(&str) -> String) -> Rig {
    let link = Link::create().unwrap_or_else(|e| panic!("{e:#}"));
    let segment = RunningSegment::spawn(&link.segment, Some(link.netns_path()), &segment)
        .unwrap_or_else(|e| panic!("{e:#}"));
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("rig.toml"), table(&link.master)).unwrap();
    Rig { link, segment, dir }
}

fn rig() -> Rig {
    rig_with(0.02)
}

impl Rig {
    fn serve(&self) -> ServerProcess {
        ServerProcess::start_with(
            self.dir.path(),
            &["--config", "rig.toml"],
            std::process::Stdio::inherit(),
        )
    }

    /// Every drive applies no torque.
    fn torque_off(&self) -> bool {
        (0..3).all(|p| self.segment.stats.applied_nm(p) == 0.0)
    }
}

fn state(server: &ServerProcess) -> serde_json::Value {
    let (status, body) = server.http("GET", "/api/state", None, None);
    assert_eq!(status, 200, "{body}");
    json(&body)
}

/// Wait until `pred` holds of the state (or fail with the last state).
fn wait_state(
    server: &ServerProcess,
    what: &str,
    max: Duration,
    pred: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let started = Instant::now();
    loop {
        let s = state(server);
        if pred(&s) {
            return s;
        }
        assert!(
            started.elapsed() < max,
            "{what}: not within {max:?}; state: mode {} fault {} drive {}",
            s["mode"],
            s["fault"],
            s["drive"]
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn motion(server: &ServerProcess, lease: &str, action: &str) -> (u16, String) {
    server.http("POST", &format!("/api/motion/{action}"), Some(lease), None)
}

/// A run's cycles: the trajectory time in periods, the tracking error's norm [m], and whether
/// the loop woke late (over 0.5 ms).
fn run_cycles(server: &ServerProcess, manifest: &serde_json::Value) -> Vec<(i64, f64, bool)> {
    let id = manifest["id"].as_str().unwrap();
    let text = std::fs::read_to_string(server.runs_dir.join(id).join("samples.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (t, ex, ey, late) = (col("t"), col("ex"), col("ey"), col("period_error_us"));
    let period_s = manifest["configuration"]["runtime"]["period_s"]
        .as_f64()
        .unwrap();
    lines
        .map(|l| {
            let f: Vec<f64> = l
                .split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect();
            let error = f[ex].hypot(f[ey]);
            assert!(error.is_finite(), "{id}: a non-finite error");
            (
                (f[t] / period_s).round() as i64,
                error,
                f[late].abs() > 500.0,
            )
        })
        .collect()
}

/// The RMS of the tracking error's norm of two runs of one trajectory over their common quiet
/// cycles [m], and the share of cycles left out. This VM stalls for tens of milliseconds at
/// times; the plant behind the bus runs in real time and moves on through a stall while the
/// simulated robot waits for it, so a stall costs the two runs differently. Cycles from 2
/// before a late wake-up in either run to 25 after it (the error's recovery) are left out of
/// both, so that both RMS are over the same stretch of the path: what is compared is the
/// tracking, not the host.
fn quiet_rms(a: &[(i64, f64, bool)], b: &[(i64, f64, bool)]) -> (f64, f64, f64) {
    use std::collections::{BTreeMap, BTreeSet};
    let mut stalled = BTreeSet::new();
    for &(t, _, late) in a.iter().chain(b) {
        if late {
            stalled.extend(t - 2..=t + 25);
        }
    }
    let b: BTreeMap<i64, f64> = b.iter().map(|&(t, e, _)| (t, e)).collect();
    let common: Vec<(f64, f64)> = a
        .iter()
        .filter_map(|&(t, e, _)| b.get(&t).map(|&eb| (t, e, eb)))
        .filter(|(t, _, _)| !stalled.contains(t))
        .map(|(_, e, eb)| (e, eb))
        .collect();
    let rms = |f: fn(&(f64, f64)) -> f64| {
        (common.iter().map(|c| f(c).powi(2)).sum::<f64>() / common.len() as f64).sqrt()
    };
    (
        rms(|c| c.0),
        rms(|c| c.1),
        1.0 - common.len() as f64 / a.len().max(b.len()) as f64,
    )
}

#[test]
fn drive_scan_lists_three_cia402_drives_with_identity_modes_and_pdos() {
    let rig = rig();
    let out = trident_tests::trident_ok(
        rig.dir.path(),
        &["drive", "scan", "--interface", &rig.link.master, "--json"],
    );
    let slaves: serde_json::Value = serde_json::from_str(&out).unwrap();
    let slaves = slaves.as_array().unwrap();
    assert_eq!(slaves.len(), 3, "{out}");
    for (position, (joint, _, _)) in MOUNTING.iter().enumerate() {
        let s = &slaves[position];
        assert_eq!(s["position"], position);
        assert_eq!(s["identity"]["vendor_id"], 0x0E51);
        assert_eq!(s["identity"]["product_code"], 0x0402);
        assert_eq!(s["identity"]["serial"], joint + 1, "{s}");
        assert_eq!(s["device_type"], 0x0002_0192);
        assert_eq!(s["cst"], true);
        assert_eq!(s["distributed_clocks"], true);
        assert_eq!(s["name"], format!("Trident sim servo {}", joint + 1));
        // The vendor's default mapping, before Trident maps its own.
        assert_eq!(s["rx_pdos"][0]["index"], 0x1600, "{s}");
        assert_eq!(s["rx_pdos"][0]["entries"][0]["index"], 0x6040);
        assert_eq!(s["tx_pdos"][0]["entries"][1]["index"], 0x6064);
    }
    let table = trident_tests::trident_ok(
        rig.dir.path(),
        &["drive", "scan", "--interface", &rig.link.master],
    );
    assert!(table.starts_with("3 slaves"), "{table}");
    assert!(table.contains("modes:pp,pv,hm,csp,csv,cst"), "{table}");
}

/// The tests that run the loop on the bus take turns: two real-time plants and two loops at
/// once on a 2-core machine would measure the machine.
static BUS_TURN: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn bus_turn() -> std::sync::MutexGuard<'static, ()> {
    BUS_TURN.lock().unwrap_or_else(|e| e.into_inner())
}

/// Whether the machine stalled the loop near the end of `cycles` (a late wake-up, or cycles
/// missing from the trajectory's time) — what a fault that ends a run early must follow for
/// the run to count as the host's and not the tracking's.
fn stalled_near_the_end(cycles: &[(i64, f64, bool)]) -> bool {
    let tail = &cycles[cycles.len().saturating_sub(100)..];
    tail.iter().any(|c| c.2) || tail.windows(2).any(|w| w[1].0 - w[0].0 > 1)
}

/// The paper circle on the bus: checks the drives' states and that every exchange of the run was
/// good; returns its cycles, or why the run does not count: it faulted right after this
/// machine stalled the loop (the plant behind the bus moved on in real time through the stall,
/// and the supervisor did its job). A fault without a stall fails the test.
fn circle_on_the_bus() -> Result<Vec<(i64, f64, bool)>, String> {
    let rig = rig();
    let server = rig.serve();
    let s = wait_state(&server, "switch on disabled", Duration::from_secs(2), |s| {
        s["drive"]["axes"][2]["state"] == "switch-on-disabled"
    });
    assert_eq!(s["drive"]["kind"], "ethercat");
    let axes = s["drive"]["axes"].as_array().unwrap();
    assert_eq!(axes.len(), 3);
    for (position, (joint, _, _)) in MOUNTING.iter().enumerate() {
        assert_eq!(axes[position]["joint"], *joint as u64, "{}", s["drive"]);
        assert_eq!(
            axes[position]["state"], "switch-on-disabled",
            "{}",
            s["drive"]
        );
    }
    start_circle(&server, PAPER_CIRCLE);
    let s = wait_state(&server, "operation enabled", Duration::from_secs(5), |s| {
        s["drive"]["axes"]
            .as_array()
            .unwrap()
            .iter()
            .all(|a| a["state"] == "operation-enabled")
    });
    assert!(s["drive"]["axes"][0]["statusword"].as_u64().unwrap() & 0x6F == 0x27);
    let ecat = wait_for_complete_run(&server, Duration::from_secs(30));
    let cycles = run_cycles(&server, &ecat);
    if ecat["end_kind"] != "completed" {
        assert!(
            stalled_near_the_end(&cycles),
            "the run ended in a fault with no stall before it: {ecat}"
        );
        return Err(format!(
            "{} after a stall of the loop, {:.2} s into the run",
            ecat["end_reason"], ecat["summary"]["duration_s"]
        ));
    }
    let samples = ecat["samples"].as_f64().unwrap();
    // Every cycle of the run exchanged with the right working counter: none lost, none wrong.
    let frames = metric(&server, "trident_bus_frames_total");
    assert!(
        frames >= samples,
        "{frames} exchanges for {samples} samples"
    );
    for counter in [
        "trident_bus_working_counter_errors_total",
        "trident_bus_lost_frames_total",
        "trident_bus_state_errors_total",
        "trident_drive_errors_total{call=\"write\"}",
    ] {
        assert_eq!(metric(&server, counter), 0.0, "{counter}");
    }
    // The post-mortem of a bus run: the drives' readings are the inputs, and the run replays
    // bit for bit (the recorder's replica found every cycle the loop's too).
    assert_eq!(
        metric(&server, "trident_recorder_replay_mismatches_total"),
        0.0
    );
    let folder = server.runs_dir.join(ecat["id"].as_str().unwrap());
    let o = trident_tests::trident(
        &server.runs_dir,
        &["replay", folder.to_str().unwrap(), "--json"],
    );
    assert_eq!(o.code, 0, "{} {}", o.stdout, o.stderr);
    let replayed = json(o.stdout.trim());
    assert_eq!(replayed["mismatches"], 0, "{replayed}");
    assert_eq!(replayed["cycles"].as_f64().unwrap(), samples, "{replayed}");
    Ok(cycles)
}

/// The same run on the simulated robot (same plant preset); its cycles.
fn circle_on_sim_drive() -> Vec<(i64, f64, bool)> {
    let dir = tempfile::tempdir().unwrap();
    let sim = ServerProcess::start(dir.path());
    start_circle(&sim, PAPER_CIRCLE);
    let reference = wait_for_complete_run(&sim, Duration::from_secs(30));
    run_cycles(&sim, &reference)
}

#[test]
fn serve_on_ethercat_tracks_the_paper_circle_like_the_simulated_robot() {
    let _turn = bus_turn();
    // Up to three pairs of runs: a pair where this machine stalled through half the cycles or
    // more, or whose two runs are more than 10 % apart (a loaded VM stalls one run more than
    // the other), is run again; one pair within 10 % passes, a systematic difference fails all
    // three.
    let mut pairs: Vec<(f64, f64, f64)> = Vec::new();
    for attempt in 1..=3 {
        let bus = match circle_on_the_bus() {
            Ok(cycles) => cycles,
            Err(why) => {
                eprintln!("paper circle, pair {attempt}: the bus run does not count: {why}");
                continue;
            }
        };
        let (e, r, left_out) = quiet_rms(&bus, &circle_on_sim_drive());
        eprintln!(
            "paper circle, NCT parameters 1, pair {attempt}: RMS tracking error {e:.3e} m on \
             EtherCAT, {r:.3e} m on SimDrive ({:.0} % of cycles left out as stalls)",
            100.0 * left_out
        );
        pairs.push((e, r, left_out));
        if left_out < 0.5 && (e - r).abs() <= 0.10 * r {
            break;
        }
    }
    assert!(
        !pairs.is_empty(),
        "this machine stalled every run on the bus into a fault: nothing to compare"
    );
    assert!(
        pairs.iter().any(|p| p.2 < 0.8),
        "this machine stalled through most of every run: too little to compare"
    );
    assert!(
        pairs
            .iter()
            .any(|&(e, r, left_out)| left_out < 0.8 && (e - r).abs() <= 0.10 * r),
        "EtherCAT against SimDrive more than 10 % apart in every pair (EtherCAT, SimDrive, \
         stalled share): {pairs:?}"
    );
}

#[test]
fn injected_bus_and_drive_faults_take_torque_off_and_reset_re_enables() {
    let _turn = bus_turn();
    let rig = rig_with(0.004);
    let server = rig.serve();
    let (status, body) = server.http("POST", "/api/lease", None, Some("{}"));
    assert_eq!(status, 200, "{body}");
    let lease = json(&body)["lease_id"].as_str().unwrap().to_string();
    let enable = |why: &str| {
        let (status, body) = motion(&server, &lease, "enable");
        assert_eq!(status, 200, "enable after {why}: {body}");
        wait_state(
            &server,
            &format!("enabled after {why}"),
            Duration::from_secs(3),
            |s| s["mode"] == "enabled",
        );
    };
    let reset = |why: &str| {
        let (status, body) = motion(&server, &lease, "reset");
        assert_eq!(status, 200, "reset after {why}: {body}");
        wait_state(
            &server,
            &format!("disabled after resetting {why}"),
            Duration::from_secs(3),
            |s| s["mode"] == "disabled" && s["fault"].is_null(),
        );
    };
    let faulted = |why: &str, kind: &str| -> serde_json::Value {
        let s = wait_state(&server, why, Duration::from_secs(5), |s| s["fault"] == kind);
        // Torque off at the drives themselves (the controlword or their own watchdog).
        let started = Instant::now();
        while !rig.torque_off() {
            assert!(
                started.elapsed() < Duration::from_secs(1),
                "{why}: torque still on"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        s
    };
    let faults = &rig.segment.faults;
    enable("start-up");

    // 1. A drive in fault: the drive fault, its axis, its code and the code's meaning.
    faults.fault_axis(1, 0x2310);
    let s = faulted("axis 1 in fault", "drive");
    let axis = &s["drive"]["axes"][1];
    assert_eq!(axis["error_code"], 0x2310, "{}", s["drive"]);
    assert_eq!(axis["error_text"], "continuous over-current");
    let detail = s["drive"]["fault_detail"].as_str().unwrap();
    assert!(
        detail.contains("axis 1 (joint 0)") && detail.contains("0x2310"),
        "{detail}"
    );
    reset("a drive fault");
    enable("a drive fault");

    // 2. Lost frames: the communication fault after `limits.max_consecutive_drive_errors`.
    let dropped = rig.segment.stats.dropped.load(Ordering::Acquire);
    faults.drop_frames(40);
    faulted("lost frames", "communication");
    assert!(metric(&server, "trident_bus_lost_frames_total") >= 3.0);
    // The burst runs its course (the loop keeps exchanging in fault) before the reset.
    let started = Instant::now();
    while rig.segment.stats.dropped.load(Ordering::Acquire) < dropped + 40 {
        assert!(
            started.elapsed() < Duration::from_secs(5),
            "the frames stopped coming"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    reset("lost frames");
    enable("lost frames");

    // 3. Corrupted frames: the working counter is wrong.
    faults.corrupt_frames(10);
    faulted("corrupted frames", "communication");
    assert!(metric(&server, "trident_bus_working_counter_errors_total") >= 3.0);
    reset("corrupted frames");
    enable("corrupted frames");

    // 4. The cable pulled: the communication fault, and the drives' own watchdog takes torque
    //    off on their side.
    rig.link.set_up(false).unwrap();
    faulted("the link down", "communication");
    rig.link.set_up(true).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    reset("the link down");
    enable("the link down");

    // 5. A refused transition: enabling times out naming the axis and where it is stuck.
    let (status, body) = motion(&server, &lease, "disable");
    assert_eq!(status, 200, "{body}");
    faults.refuse_state(2, Some(State402::SwitchedOn));
    let (status, body) = motion(&server, &lease, "enable");
    assert_eq!(status, 200, "{body}");
    let s = faulted("a refused transition", "enable-timeout");
    let detail = s["drive"]["fault_detail"].as_str().unwrap();
    assert!(
        detail.contains("axis 2 (joint 1) stuck in ready-to-switch-on"),
        "{detail}"
    );
    faults.refuse_state(2, None);
    reset("a refused transition");
    enable("a refused transition");

    // 6. A frozen axis during motion: the feedback stops matching the motion.
    start_circle_on(&server, &lease);
    std::thread::sleep(Duration::from_millis(300));
    faults.freeze_axis(0, true);
    let s = faulted("a frozen axis", "communication");
    let detail = s["drive"]["fault_detail"].as_str().unwrap();
    assert!(
        detail.contains("axis 0 (joint 2): inputs frozen"),
        "{detail}"
    );
    let started = Instant::now();
    while !rig.torque_off() {
        assert!(
            started.elapsed() < Duration::from_secs(2),
            "frozen axis: torque still on"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    faults.freeze_axis(0, false);
    reset("a frozen axis");
    enable("a frozen axis");
    assert_eq!(
        rig.segment.stats.controlword[0].load(Ordering::Acquire) & 0x0F,
        0x0F,
        "enabled again"
    );
}

fn start_circle_on(server: &ServerProcess, lease: &str) {
    let (status, body) = server.http("POST", "/api/trajectory", Some(lease), Some(PAPER_CIRCLE));
    assert_eq!(status, 200, "{body}");
    let (status, body) = server.http("POST", "/api/motion/start", Some(lease), None);
    assert_eq!(status, 200, "{body}");
}

/// Without CAP_NET_RAW (root with it dropped from the bounding set, by util-linux's setpriv),
/// the master says what it needs instead of failing obscurely.
#[test]
fn without_cap_net_raw_the_master_says_what_it_needs() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new("setpriv")
        .args(["--bounding-set", "-net_raw", "--"])
        .arg(trident_tests::trident_bin())
        .args(["drive", "scan", "--interface", "lo"])
        .current_dir(dir.path())
        .output()
        .expect("setpriv (util-linux) runs trident without CAP_NET_RAW");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("raw sockets need root or CAP_NET_RAW") && stderr.contains("setcap"),
        "{stderr}"
    );
}

/// `trident serve` on a bus that is not the configured one: it must exit (within a bound far
/// above its bring-up), with the reason on stderr.
fn serve_refusal(rig: &Rig) -> String {
    let mut child = std::process::Command::new(trident_tests::trident_bin())
        .args(["serve", "--listen", "127.0.0.1:0", "--config", "rig.toml"])
        .current_dir(rig.dir.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if started.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("serve started on a bus that is not the configured one");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(!status.success(), "{stderr}");
    stderr
}

#[test]
fn serve_refuses_a_bus_that_is_not_the_configured_one() {
    let _turn = bus_turn();
    let table = |interface: &str| drive_table(interface, 0.02);

    // A drive without cyclic synchronous torque (pp, pv, csp only).
    let mut segment = segment_config();
    segment.servos[1].supported_modes = 0b1000_0011;
    let e = serve_refusal(&rig_of(segment, table));
    assert!(
        e.contains("bus position 1") && e.contains("does not offer cyclic synchronous torque"),
        "{e}"
    );

    // An identity that is not the configured one (the table wants serial 1 for joint 0).
    let mut segment = segment_config();
    segment.servos[1].identity.serial = 7;
    let e = serve_refusal(&rig_of(segment, table));
    assert!(
        e.contains("axis 0: no drive on the bus has vendor") && e.contains("serial 1"),
        "{e}"
    );

    // Two drives where three are configured.
    let mut segment = segment_config();
    segment.servos.truncate(2);
    let e = serve_refusal(&rig_of(segment, table));
    assert!(
        e.contains("found 2 EtherCAT slaves, the configuration has 3 axes"),
        "{e}"
    );

    // A configured scaling the drive contradicts.
    let e = serve_refusal(&rig_of(segment_config(), |interface| {
        table(interface).replace(
            "joint = 1\nposition = 2\n",
            "joint = 1\nposition = 2\ngear_ratio = 100.0\n",
        )
    }));
    assert!(e.contains("`drive.axes[1].gear_ratio` is 100"), "{e}");
}

#[test]
fn drives_without_distributed_clocks_run_free_and_say_so() {
    let _turn = bus_turn();
    let mut segment = segment_config();
    segment.servos[2].distributed_clocks = false;
    let rig = rig_of(segment, |interface| drive_table(interface, 0.02));
    let server = rig.serve();
    let s = state(&server);
    let details = s["drive"]["details"].to_string();
    assert!(
        details.contains("not supported by every drive (free run)"),
        "{details}"
    );
    let (status, body) = server.http("POST", "/api/lease", None, Some("{}"));
    assert_eq!(status, 200, "{body}");
    let lease = json(&body)["lease_id"].as_str().unwrap().to_string();
    let (status, body) = motion(&server, &lease, "enable");
    assert_eq!(status, 200, "{body}");
    wait_state(
        &server,
        "enabled, free-running",
        Duration::from_secs(3),
        |s| s["mode"] == "enabled",
    );
}

/// Issue 32, §3: the master sets each drive's own torque limit (0x6072) from the limit it
/// enforces itself, rounded up, and the drive's reactions to a quick stop, a fault and a lost
/// master (0x605A = 2, 0x605E = 0, 0x6007 = 1: each ends in torque off); the details say the
/// limit. Before, 0x6072 stayed at the drive's default (here 300 %).
#[test]
fn bring_up_sets_each_drives_torque_limit_and_reactions() {
    let _turn = bus_turn();
    let rig = rig();
    let server = rig.serve();
    let s = state(&server);
    let details: Vec<String> = s["drive"]["details"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d.as_str().unwrap().to_string())
        .collect();
    for p in 0..3 {
        let settings: Vec<i64> = rig.segment.stats.settings[p]
            .iter()
            .map(|v| v.load(std::sync::atomic::Ordering::Acquire))
            .collect();
        assert_eq!(&settings[1..], [2, 0, 1], "bus position {p}: {settings:?}");
        let max_torque = settings[0];
        assert_ne!(max_torque, 3000, "left at the drive's default");
        assert!(
            details
                .iter()
                .any(|d| d.contains(&format!("bus position {p},"))
                    && d.contains(&format!("max torque {max_torque} ‰"))),
            "{details:?}"
        );
    }
}

/// Issue 32, §3: mode of operation display (0x6061) was read and never used. An enabled axis
/// that shows another mode than cyclic synchronous torque (here 8, cyclic synchronous
/// position, as a drive switched by its own panel would) is a drive fault: torque off.
#[test]
fn an_enabled_axis_out_of_cyclic_synchronous_torque_is_a_fault() {
    let _turn = bus_turn();
    let rig = rig();
    let server = rig.serve();
    let (status, body) = server.http("POST", "/api/lease", None, Some("{}"));
    assert_eq!(status, 200, "{body}");
    let lease = json(&body)["lease_id"].as_str().unwrap().to_string();
    let (status, body) = motion(&server, &lease, "enable");
    assert_eq!(status, 200, "{body}");
    wait_state(&server, "enabled", Duration::from_secs(3), |s| {
        s["mode"] == "enabled"
    });
    rig.segment.faults.show_mode(2, Some(8));
    wait_state(&server, "a drive fault", Duration::from_secs(3), |s| {
        s["fault"] == "drive"
    });
    let started = Instant::now();
    while !rig.torque_off() {
        assert!(
            started.elapsed() < Duration::from_secs(1),
            "torque still on"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    rig.segment.faults.show_mode(2, None);
}

/// Issue 32, §7: a reset on EtherCAT answered "cleared" after five periods while a drive whose
/// cause was still there faulted again about half a second later. The reset is now watched for
/// the drive's settle time (a second on EtherCAT): it answers 409 `fault_not_cleared`; once
/// the cause is gone, a reset clears.
#[test]
fn a_reset_is_not_reported_cleared_when_the_drive_faults_again_half_a_second_later() {
    let _turn = bus_turn();
    let rig = rig();
    let server = rig.serve();
    let (status, body) = server.http("POST", "/api/lease", None, Some("{}"));
    assert_eq!(status, 200, "{body}");
    let lease = json(&body)["lease_id"].as_str().unwrap().to_string();
    let (status, body) = motion(&server, &lease, "enable");
    assert_eq!(status, 200, "{body}");
    wait_state(&server, "enabled", Duration::from_secs(3), |s| {
        s["mode"] == "enabled"
    });
    // 250 frames: half a second at 2 ms.
    rig.segment.faults.persistent_fault(0, Some((0x2310, 250)));
    wait_state(&server, "the drive fault", Duration::from_secs(3), |s| {
        s["fault"] == "drive"
    });
    let started = Instant::now();
    let (status, body) = motion(&server, &lease, "reset");
    eprintln!("reset answered {status} after {:?}", started.elapsed());
    assert_eq!(status, 409, "a reset reported cleared: {body}");
    assert_eq!(json(&body)["error"]["code"], "fault_not_cleared", "{body}");
    assert_eq!(state(&server)["fault"], "drive");
    rig.segment.faults.persistent_fault(0, None);
    let (status, body) = motion(&server, &lease, "reset");
    assert_eq!(status, 200, "the cause is gone: {body}");
    assert!(state(&server)["fault"].is_null());
}

/// Issue 32, §3: the bus reached OP in the drive's start-up and then sent nothing while the
/// server started its threads, longer than the drives' default 10 ms watchdog. With the
/// default watchdog the drives stay in OP from start-up to the first cycle (the exchange is
/// kept alive until the loop takes the bus over), and enable.
#[test]
fn the_default_drive_watchdog_holds_through_start_up() {
    let _turn = bus_turn();
    let rig = rig_of(segment_config(), |interface| {
        // The default watchdog (10 ms), with a frame timeout inside it.
        drive_table(interface, 0.004).replace("watchdog_s = 0.05\n", "")
    });
    let server = rig.serve();
    std::thread::sleep(Duration::from_millis(300));
    for p in 0..3 {
        let al = rig.segment.stats.al_state[p].load(std::sync::atomic::Ordering::Acquire);
        assert_eq!(
            al, 8,
            "bus position {p}: AL state {al:#x} (8 = OP, +0x10 error)"
        );
    }
    let (status, body) = server.http("POST", "/api/lease", None, Some("{}"));
    assert_eq!(status, 200, "{body}");
    let lease = json(&body)["lease_id"].as_str().unwrap().to_string();
    let (status, body) = motion(&server, &lease, "enable");
    assert_eq!(status, 200, "{body}");
    wait_state(&server, "enabled", Duration::from_secs(3), |s| {
        s["mode"] == "enabled"
    });
}

/// Issue 32, §3: the factor group was never read. A drive whose feed constant (0x6092) puts its
/// position in user units (here 360 000 per shaft revolution, not the 6 553 600 increments the
/// scaling takes) is refused at start-up, naming the axis and the value to set.
#[test]
fn serve_refuses_a_drive_whose_position_is_not_in_increments() {
    let _turn = bus_turn();
    let mut segment = segment_config();
    segment.servos[1].feed_constant = Some(360_000);
    let rig = rig_of(segment, |interface| drive_table(interface, 0.02));
    let refusal = serve_refusal(&rig);
    assert!(
        refusal.contains("feed constant 0x6092 is 360000") && refusal.contains("6553600:1"),
        "{refusal}"
    );
}

/// The median of `v` (sorted in place).
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Issue 32, §2: the loop ran a fixed grid on the host clock while SYNC0 runs on the drives'
/// distributed clock, so at tens of ppm the frame drifted across SYNC0 within seconds. With
/// the drives' clocks 100 ppm fast, 62 s is three crossings' worth of drift (2 ms each at
/// 0.2 µs per cycle); the loop steered by the measured phase keeps each 5-s block's median
/// phase within ±100 µs of where it started (unsteered, it would walk 1 ms per block).
#[test]
fn the_loop_holds_its_phase_on_drives_whose_clock_runs_100_ppm_fast() {
    let _turn = bus_turn();
    let mut segment = segment_config();
    segment.clock_drift_ppm = 100.0;
    let rig = rig_of(segment, |interface| drive_table(interface, 0.02));
    let server = rig.serve();
    let period_s = 0.002;
    let offset = |s: &serde_json::Value| s["drive"]["bus"]["dc_cycle_offset_s"].as_f64().unwrap();
    // The lock learns its target over its first exchanges.
    std::thread::sleep(Duration::from_secs(2));
    let mut blocks: Vec<f64> = Vec::new();
    let mut reference = None;
    for _ in 0..12 {
        let mut block = Vec::new();
        let until = Instant::now() + Duration::from_secs(5);
        while Instant::now() < until {
            let phase = offset(&state(&server));
            let r = *reference.get_or_insert(phase);
            // Wrapped into (−period/2, period/2].
            let d = (phase - r).rem_euclid(period_s);
            block.push(if d > period_s / 2.0 { d - period_s } else { d });
            std::thread::sleep(Duration::from_millis(100));
        }
        blocks.push(median(&mut block));
    }
    let s = state(&server);
    eprintln!(
        "block medians of the phase against its start [µs]: {:?}; lost frames {}",
        blocks.iter().map(|b| (b * 1e6).round()).collect::<Vec<_>>(),
        s["drive"]["bus"]["lost_frames"]
    );
    for (k, b) in blocks.iter().enumerate() {
        assert!(
            b.abs() < 100e-6,
            "block {k}: the phase moved {:.0} µs",
            b * 1e6
        );
    }
}

/// Issue 32, §3, on the simulated segment: drives with 2048 counts per motor revolution (here
/// through the rig's 50:1, 0.031 rad/s per count at the joint at 2 ms). Start-up says the rates
/// are filtered for them, and the robot runs a circle on the bus without a fault.
#[test]
fn coarse_encoders_on_the_bus_are_filtered_and_the_robot_runs() {
    let _turn = bus_turn();
    let mut segment = segment_config();
    for servo in &mut segment.servos {
        servo.counts_per_revolution = 2048;
    }
    let rig = rig_of(segment, |interface| drive_table(interface, 0.02));
    let server = rig.serve();
    let s = state(&server);
    let details = s["drive"]["details"].to_string();
    assert!(
        details.contains("coarse encoders") && details.contains("low-pass filtered at"),
        "{details}"
    );
    let (status, body) = server.http("POST", "/api/lease", None, Some("{}"));
    assert_eq!(status, 200, "{body}");
    let lease = json(&body)["lease_id"].as_str().unwrap().to_string();
    let (status, body) = motion(&server, &lease, "enable");
    assert_eq!(status, 200, "{body}");
    wait_state(&server, "enabled", Duration::from_secs(3), |s| {
        s["mode"] == "enabled"
    });
    start_circle_on(&server, &lease);
    wait_state(&server, "running", Duration::from_secs(5), |s| {
        s["mode"] == "running"
    });
    let done = wait_state(&server, "the circle done", Duration::from_secs(30), |s| {
        s["mode"] == "enabled" || s["mode"] == "fault"
    });
    assert_eq!(done["mode"], "enabled", "{}", done);
    assert!(done["fault"].is_null(), "{}", done);
}

/// Issue 32, §3: the SI units were never read. A drive that reports position in tenths of a
/// degree (0x60A8 = 0xFF410000) is refused at start-up, naming the axis and the value to set.
#[test]
fn serve_refuses_a_drive_whose_position_unit_is_not_increments() {
    let _turn = bus_turn();
    let mut segment = segment_config();
    segment.servos[2].si_unit_position = 0xFF41_0000;
    let rig = rig_of(segment, |interface| drive_table(interface, 0.02));
    let refusal = serve_refusal(&rig);
    assert!(
        refusal.contains("axis ")
            && refusal.contains("0x60A8 is 0xff410000")
            && refusal.contains("set SI unit position 0x60A8 to 0x00b50000"),
        "{refusal}"
    );
}
