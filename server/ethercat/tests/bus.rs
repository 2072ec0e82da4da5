//! The master against the simulated segment over a veth pair (root: the test creates the
//! namespace and the pair). The master's cycle (`read`, then `write` with its exchange) neither
//! allocates nor frees on the loop's thread: a counting global allocator, per thread, watches
//! hundreds of cycles with the drives enabled and torques changing every cycle (the TX/RX and
//! segment threads are not the control thread and are not counted).

use std::time::{Duration, Instant};
use trident_alloc_count::{Counting, calls};

use std::sync::atomic::Ordering;

use nalgebra::Vector3;
use trident_ecat_sim::{Link, RunningSegment, SegmentConfig};
use trident_ethercat::EthercatDrive;
use trident_ethercat::config::{DriveConfig, DriveKind};
use trident_runtime::{CycleTime, Drive, DriveFeedback, DriveState};

#[global_allocator]
static GLOBAL: Counting = Counting;

fn setup() -> (Link, RunningSegment, DriveConfig) {
    let link = Link::create().expect("a veth pair");
    let segment = RunningSegment::spawn(
        &link.segment,
        Some(link.netns_path()),
        &SegmentConfig::robot("paper").unwrap(),
    )
    .expect("the simulated segment");
    let config = DriveConfig {
        kind: DriveKind::Ethercat,
        interface: Some(link.master.clone()),
        frame_timeout_s: 0.05,
        ..DriveConfig::default()
    };
    (link, segment, config)
}

fn cycle(drive: &mut EthercatDrive, n: u64, torque: Vector3<f64>) -> DriveFeedback {
    let mut fb = DriveFeedback::default();
    drive
        .read(
            &CycleTime {
                now_ns: n * 2_000_000,
                deadline_ns: n * 2_000_000,
                dt_s: 0.002,
            },
            &mut fb,
        )
        .unwrap();
    let _ = drive.write(&torque);
    fb
}

#[test]
fn the_master_brings_three_drives_up_and_enables_them() {
    let (_link, segment, config) = setup();
    let mut drive = EthercatDrive::new(config, 0.002, 30.0);
    let info = drive.start().expect("the bus comes up");
    eprintln!("{info:#?}");
    for n in 0..5 {
        cycle(&mut drive, n, Vector3::zeros());
    }
    drive.enable().unwrap();
    let mut state = DriveState::Disabled;
    for n in 5..30 {
        state = cycle(&mut drive, n, Vector3::zeros()).state;
        if state == DriveState::Enabled {
            break;
        }
    }
    assert_eq!(state, DriveState::Enabled);
    for n in 30..60 {
        cycle(&mut drive, n, Vector3::new(1.0, -1.0, 0.5));
    }
    let applied: Vec<f64> = (0..3).map(|p| segment.stats.applied_nm(p)).collect();
    assert!(
        (applied[0] - 1.0).abs() < 0.02 && (applied[1] + 1.0).abs() < 0.02,
        "{applied:?}"
    );
    let bus = drive.monitor().bus.snapshot();
    assert_eq!(bus.working_counter_errors, 0);
    assert_eq!(bus.lost_frames, 0);
    drive.disable().unwrap();
    cycle(&mut drive, 61, Vector3::zeros());
    cycle(&mut drive, 62, Vector3::zeros());
    assert_eq!(segment.stats.applied_nm(0), 0.0);
    assert_eq!(segment.stats.controlword[0].load(Ordering::Acquire), 0);
    drive.stop();
}

#[test]
fn bus_cycles_neither_allocate_nor_free() {
    // The counter counts.
    let before = calls();
    drop(std::hint::black_box(vec![0u8; 16]));
    assert!(calls() >= before + 2);
    let (_link, _segment, config) = setup();
    let mut drive = EthercatDrive::new(config, 0.002, 30.0);
    drive.start().expect("the bus comes up");
    let epoch = Instant::now();
    let mut feedback = DriveFeedback::default();
    let mut cycle = |drive: &mut EthercatDrive, k: u64, torque: Vector3<f64>| {
        let deadline = epoch + Duration::from_millis(2 * k);
        std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
        let now_ns = epoch.elapsed().as_nanos() as u64;
        let time = CycleTime {
            now_ns,
            deadline_ns: 2_000_000 * k,
            dt_s: 0.002,
        };
        drive.read(&time, &mut feedback).unwrap();
        let _ = drive.write(&torque);
        feedback.state
    };
    // Warm up and enable (the first cycles may grow buffers once).
    drive.enable().unwrap();
    let mut k = 0;
    while cycle(&mut drive, k, Vector3::zeros()) != DriveState::Enabled {
        k += 1;
        assert!(k < 500, "the drives did not enable");
    }
    for _ in 0..50 {
        k += 1;
        cycle(&mut drive, k, Vector3::zeros());
    }
    let before = calls();
    for i in 0..500 {
        k += 1;
        let t = (i as f64 * 0.01).sin();
        cycle(&mut drive, k, Vector3::new(t, -t, 0.5 * t));
    }
    let counted = calls() - before;
    let bus = drive.monitor().bus.snapshot();
    drive.stop();
    assert_eq!(
        counted, 0,
        "500 bus cycles made {counted} allocator calls on the loop's thread ({bus:?})"
    );
}

/// Issue 32, §3: a lost frame was timed out by ethercrab's timer on async-io's helper thread
/// (normal priority) while the loop blocked on it. The loop's own thread gives up at the frame
/// timeout: the lost frame is counted there, and the next cycle exchanges as before.
#[test]
fn a_lost_frame_times_out_on_the_loops_own_thread() {
    let (_link, segment, config) = setup();
    let mut drive = EthercatDrive::new(config, 0.002, 30.0);
    drive.start().expect("the bus comes up");
    for n in 0..5 {
        cycle(&mut drive, n, Vector3::zeros());
    }
    let counters = drive.txrx_counters().expect("the TX/RX thread's counters");
    assert_eq!(counters.timed_out_on_caller.load(Ordering::Relaxed), 0);
    segment.faults.drop_frames(1);
    let mut fb = DriveFeedback::default();
    let time = CycleTime {
        now_ns: 5 * 2_000_000,
        deadline_ns: 5 * 2_000_000,
        dt_s: 0.002,
    };
    // The exchange goes out with the cycle's write.
    let _ = drive.read(&time, &mut fb);
    let _ = drive.write(&Vector3::zeros());
    assert_eq!(
        counters.timed_out_on_caller.load(Ordering::Relaxed),
        1,
        "the lost frame was not timed out on the loop's thread"
    );
    assert_eq!(drive.monitor().bus.snapshot().lost_frames, 1);
    for n in 6..10 {
        cycle(&mut drive, n, Vector3::zeros());
    }
    assert_eq!(
        drive.monitor().bus.snapshot().lost_frames,
        1,
        "later frames were lost too"
    );
    drive.stop();
}
