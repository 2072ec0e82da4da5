//! What the triggered scope and the flight recorder cost per cycle on their thread.
//!
//! - `scope_history`: one cycle into the flight recorder's history (10 s at 2 ms), no capture
//!   armed: what every cycle costs when nobody uses the scope.
//! - `scope_8_armed`: the same with 8 level captures armed that never fire (each checks its
//!   trigger every cycle).
//! - `scope_normal_firing`: a normal-mode capture of 0.1 s re-arming on a signal that crosses
//!   its level every 50 cycles (a window copied out of the history each time).
//! - `scope_flight_window`: a fault's flight recorder window (10 s of history, 1 s after): per
//!   cycle of the 550 it takes from the fault on, the copy of the 5000-cycle history included.
//!
//! `cargo bench -p trident --bench scope`; beside the live loop: `scripts/scope-bench`.

use criterion::{Criterion, criterion_group, criterion_main};
use trident::capture::scope::{Scope, ScopeSettings};
use trident::capture::spec::CaptureRequest;
use trident::run_row::RunRow;
use trident_runtime::{FaultKind, Mode, Sample};

const PERIOD: f64 = 0.002;

fn settings() -> ScopeSettings {
    ScopeSettings {
        period_s: PERIOD,
        history_rows: 5000,
        flight_post_rows: 500,
        flight_recorder: true,
        max_captures: 64,
        windows_in_memory: 8,
    }
}

fn row(seq: u64) -> RunRow {
    let mut r = RunRow::from_sample(&Sample {
        seq,
        time_s: seq as f64 * PERIOD,
        mode: Mode::Running,
        ..Sample::default()
    });
    // A triangle wave crossing 0.5 every 50 cycles.
    r.ex = ((seq % 100) as f64 - 50.0).abs() / 50.0;
    r
}

fn armed(json: &str) -> trident::capture::spec::CaptureSpec {
    serde_json::from_str::<CaptureRequest>(json)
        .unwrap()
        .check(PERIOD, 5000)
        .unwrap()
}

fn scope(c: &mut Criterion) {
    let mut done = Vec::new();
    fn fill(scope: &mut Scope, seq: &mut u64) {
        let mut done = Vec::new();
        for _ in 0..6000 {
            scope.process(&row(*seq), 0, &mut done);
            *seq += 1;
        }
    }
    let (mut plain, mut seq) = (Scope::new(settings(), Vec::new()), 0);
    fill(&mut plain, &mut seq);
    c.bench_function("scope_history", |b| {
        b.iter(|| {
            plain.process(&row(seq), 0, &mut done);
            seq += 1;
        })
    });
    let (mut eight, mut seq) = (Scope::new(settings(), Vec::new()), 0);
    for _ in 0..8 {
        eight
            .arm(
                armed(
                    r#"{"signals":["ex","x"],"trigger":{"signal":"ex","level":7},"duration_s":1}"#,
                ),
                0,
            )
            .unwrap();
    }
    fill(&mut eight, &mut seq);
    c.bench_function("scope_8_armed", |b| {
        b.iter(|| {
            eight.process(&row(seq), 0, &mut done);
            seq += 1;
        })
    });
    let (mut firing, mut seq) = (Scope::new(settings(), Vec::new()), 0);
    firing
        .arm(armed(r#"{"signals":["ex"],"trigger":{"signal":"ex","level":0.5,"edge":"either"},"duration_s":0.1,"mode":"normal","pre_trigger_percent":50}"#), 0)
        .unwrap();
    fill(&mut firing, &mut seq);
    c.bench_function("scope_normal_firing", |b| {
        b.iter(|| {
            firing.process(&row(seq), 0, &mut done);
            seq += 1;
            done.clear();
        })
    });
    c.bench_function("scope_flight_window", |b| {
        b.iter_custom(|iters| {
            let mut total = std::time::Duration::ZERO;
            for _ in 0..iters {
                let mut s = Scope::new(settings(), Vec::new());
                let mut seq = 0;
                fill(&mut s, &mut seq);
                let started = std::time::Instant::now();
                for k in 0..550 {
                    let mut r = row(seq + k);
                    r.mode = Mode::Fault;
                    r.fault = FaultKind::FollowingError;
                    s.process(&r, 0, &mut done);
                }
                total += started.elapsed() / 550;
                done.clear();
            }
            total
        })
    });
}

criterion_group!(benches, scope);
criterion_main!(benches);
