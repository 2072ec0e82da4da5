//! The loop's timing with and without snapshots rendering beside it: the real loop thread on
//! the real clock runs a circle of many turns for a few seconds idle, then as long
//! while a SCHED_IDLE thread renders 800×800 snapshots back to back, as the server's render
//! thread does. Prints the period error's median and p99, overruns and cycles of each phase,
//! and their ratios. (A benchmark, not a test: on a shared machine both phases move.)
//!
//! `cargo bench -p trident --bench snapshot_load [-- SECONDS] [--fifo] [--shared-cpu]`
//! (`--fifo`: the loop under SCHED_FIFO 80, as a real deployment runs it; `--shared-cpu`: the
//! renderer's threads may run on the loop's CPU, where by default — as in the server — the loop
//! has a CPU of its own).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use trident::render::{Renderer, Scene};
use trident_control::{ControllerConfig, ControllerGains, PlantConfig, RobotDescription};
use trident_runtime::{
    Command, MonotonicClock, ReadOutcome, Runtime, RuntimeConfig, Sample, SimDrive, build,
};

struct Phase {
    cycles: u64,
    overruns: u64,
    p50_us: f64,
    p99_us: f64,
    rendered: u64,
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((q * sorted.len() as f64) as usize).min(sorted.len() - 1)]
}

fn main() {
    // `cargo bench` passes `--bench` (3 s phases); `cargo test` runs it once, briefly, to see
    // that it works. A number is the phase length.
    let args: Vec<String> = std::env::args().skip(1).collect();
    let benching = args.iter().any(|a| a == "--bench");
    let seconds: f64 = args
        .iter()
        .find_map(|a| a.parse().ok())
        .unwrap_or(if benching { 3.0 } else { 0.3 });
    let robot = RobotDescription::default_robot();
    let mut config = RuntimeConfig::default();
    if args.iter().any(|a| a == "--fifo") {
        config.realtime.fifo_priority = Some(80);
    }
    config.realtime.exclusive_cpu = !args.iter().any(|a| a == "--shared-cpu");
    // As `trident serve` does, before the renderer's threads start.
    trident_runtime::realtime::partition(&mut config.realtime);
    let drive = SimDrive::new(
        &robot,
        &PlantConfig::preset("paper").unwrap(),
        config.period_s,
    )
    .unwrap();
    let (control_loop, handle) = build(
        config,
        &robot,
        Box::new(drive),
        ControllerConfig::new(ControllerGains::NCT_PAPER_1),
    )
    .unwrap();
    let runtime = Runtime::spawn(control_loop, handle.clone(), MonotonicClock).unwrap();
    let scheduling = runtime.realtime().to_string();
    let t = Duration::from_secs(2);
    handle.command(Command::Enable, t).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    handle
        .load(trident_runtime::sim_rig::endless_circle(), true)
        .unwrap();
    handle.command(Command::Start, t).unwrap();
    std::thread::sleep(Duration::from_secs(1));

    let outline = handle.workspace_outline().to_vec();
    let rendering = Arc::new(AtomicBool::new(false));
    let rendered = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    let render_thread = {
        let (rendering, rendered, done) = (rendering.clone(), rendered.clone(), done.clone());
        let robot = robot.clone();
        std::thread::Builder::new()
            .name("bench-render".into())
            .spawn(move || {
                // Under SCHED_IDLE, as the server puts its snapshot renderer.
                trident_runtime::realtime::lower_to_idle();
                let renderer = Renderer::new().expect("a graphics adapter");
                let scene = Scene::at_rest(&robot, outline, robot.home_m);
                while !done.load(Ordering::Relaxed) {
                    if rendering.load(Ordering::Relaxed) {
                        renderer.render_png(&scene, 800, 800).unwrap();
                        rendered.fetch_add(1, Ordering::Relaxed);
                    } else {
                        std::thread::sleep(Duration::from_millis(5));
                    }
                }
            })
            .unwrap()
    };

    let measure = |with_snapshots: bool| -> Phase {
        rendering.store(with_snapshots, Ordering::Relaxed);
        let rendered_before = rendered.load(Ordering::Relaxed);
        let before = handle.stats();
        let mut reader = handle.subscribe();
        let mut errors = Vec::new();
        let mut s = Sample::default();
        let started = Instant::now();
        while started.elapsed().as_secs_f64() < seconds {
            while reader.next(&mut s) == ReadOutcome::Record {
                errors.push(s.period_error_s * 1e6);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        rendering.store(false, Ordering::Relaxed);
        let after = handle.stats();
        errors.sort_by(f64::total_cmp);
        Phase {
            cycles: after.cycles - before.cycles,
            overruns: after.overruns - before.overruns,
            p50_us: quantile(&errors, 0.5),
            p99_us: quantile(&errors, 0.99),
            rendered: rendered.load(Ordering::Relaxed) - rendered_before,
        }
    };
    let idle = measure(false);
    let loaded = measure(true);
    done.store(true, Ordering::Relaxed);
    let _ = render_thread.join();
    runtime.shutdown();
    println!(
        "loop period error with and without snapshots rendering, {seconds} s each (2 ms period); loop thread: {scheduling}"
    );
    println!("phase              cycles  overruns  p50 [µs]  p99 [µs]  snapshots");
    for (name, p) in [("no snapshots", &idle), ("snapshots (idle)", &loaded)] {
        println!(
            "{name:<17} {:>7} {:>9} {:>9.1} {:>9.1} {:>10}",
            p.cycles, p.overruns, p.p50_us, p.p99_us, p.rendered
        );
    }
    println!(
        "ratio with/without: p50 {:.2}, p99 {:.2}, overruns {} vs {}",
        loaded.p50_us / idle.p50_us,
        loaded.p99_us / idle.p99_us,
        loaded.overruns,
        idle.overruns
    );
}
