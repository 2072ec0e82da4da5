//! The loop's compute time per stage with every cache hot: the paper circle stepped back to
//! back on a virtual clock (no sleeps, no wake-ups), 100 000 cycles after 1 000 to warm up;
//! then, as a control, a fixed piece of work timed the same way. Set against `trident
//! rt-check`'s stages (the same cycle on the real clock, sleeping between cycles) it tells the
//! work's own spread from what sleeping costs it, and both from the machine's.
//!
//! ```sh
//! cargo run --release -p trident-runtime --example hot_cycle [CYCLES]
//! ```

use trident_control::ControllerGains;
use trident_runtime::{Command, RuntimeConfig, SimRig, Stage};

fn main() {
    let cycles: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(100_000);
    let mut rig = SimRig::with_plant(
        "paper",
        RuntimeConfig::default(),
        ControllerGains::NCT_PAPER_1,
    );
    rig.command(Command::Enable).expect("enable");
    rig.stepper.run(5);
    rig.load(trident_runtime::sim_rig::endless_circle(), true)
        .expect("load");
    rig.command(Command::Start).expect("start");
    rig.stepper.run(1_000);
    // The warm-up's cycles out of the figures.
    let before = rig.handle.stats();
    // The whole cycle (the virtual clock's compute time is 0), plant step included.
    let mut whole_us: Vec<f64> = Vec::with_capacity(cycles);
    for _ in 0..cycles {
        let start = std::time::Instant::now();
        rig.stepper.run(1);
        whole_us.push(start.elapsed().as_secs_f64() * 1e6);
    }
    let after = rig.handle.stats();
    whole_us.sort_by(f64::total_cmp);
    let q = |p: f64| whole_us[((whole_us.len() - 1) as f64 * p) as usize];
    println!(
        "{cycles} hot cycles (the first {} were warm-up) [µs]: p50 / p99 / p99.9 / max",
        before.cycles
    );
    let mut sum_p50 = 0.0;
    for stage in Stage::ALL {
        let q = after.stages_us.get(stage);
        sum_p50 += q.p50;
        println!(
            "  {:<12} {:7.2} / {:7.2} / {:7.2} / {:8.2}   p99/p50 {:.1}",
            stage.name(),
            q.p50,
            q.p99,
            q.p999,
            q.max,
            q.p99 / q.p50.max(1e-3)
        );
    }
    println!("  stages' p50 sum {sum_p50:.2}");
    // The control: the same work every time (a fixed chain of square roots, about as long as
    // the cycle's compute), timed the same way. Its spread is the machine's, not the loop's.
    let mut fixed_us: Vec<f64> = Vec::with_capacity(cycles);
    let mut x = 2.0f64;
    for _ in 0..cycles {
        let start = std::time::Instant::now();
        for _ in 0..400 {
            x = std::hint::black_box(x.sqrt() + 1.0);
        }
        fixed_us.push(start.elapsed().as_secs_f64() * 1e6);
    }
    fixed_us.sort_by(f64::total_cmp);
    let f = |p: f64| fixed_us[((fixed_us.len() - 1) as f64 * p) as usize];
    println!(
        "  fixed work   {:7.2} / {:7.2} / {:7.2} / {:8.2}   p99/p50 {:.1}  (the machine's own spread)",
        f(0.5),
        f(0.99),
        f(0.999),
        f(1.0),
        f(0.99) / f(0.5)
    );
    println!(
        "  whole cycle  {:7.2} / {:7.2} / {:7.2} / {:8.2}   p99/p50 {:.1}  (with the plant step)",
        q(0.5),
        q(0.99),
        q(0.999),
        q(1.0),
        q(0.99) / q(0.5)
    );
}
