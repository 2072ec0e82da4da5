//! What the rerun sink costs per logged cycle.
//!
//! - `sink_thread`: the sink thread's own work for one batch of 500 cycles (build the columns,
//!   hand them to the SDK), with a sink that discards what it is given: the SDK's batcher and
//!   encoder run on their own threads.
//! - `to_file`: 10 000 cycles all the way into an `.rrd` file (every thread's work, flushed).
//!
//! `cargo bench -p trident --bench rerun`; quote per-cycle medians (the time ÷ the cycles).

use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{Vector2, Vector3};
use rerun::RecordingStreamBuilder;
use rerun::sink::{LogSink, SinkFlushError};
use trident::viewer::cycles::{CycleBatch, CycleRow, LoopTiming};
use trident_control::RobotDescription;
use trident_runtime::Mode;

/// Takes everything, keeps nothing.
struct Discard;

impl LogSink for Discard {
    fn send(&self, _msg: rerun::log::LogMsg) {}
    fn flush_blocking(&self, _timeout: Duration) -> Result<(), SinkFlushError> {
        Ok(())
    }
}

/// Cycles along the paper's circle, as the loop would publish them.
fn rows(n: usize) -> Vec<CycleRow> {
    let robot = RobotDescription::default_robot();
    let mechanism = robot.mechanism();
    (0..n)
        .map(|k| {
            let t = k as f64 * 0.002;
            let p = Vector2::new(0.29 + 0.06 * (3.0 * t).sin(), 0.25 + 0.06 * (3.0 * t).cos());
            let q = mechanism
                .joint_angles(&p, None)
                .map_or(Vector3::zeros(), |a| a.active_rad);
            CycleRow {
                seq: k as u64,
                time_s: t,
                mode: Mode::Running,
                position_m: p,
                reference_m: p + Vector2::new(1e-5, -1e-5),
                error_m: Vector2::new(1e-5, -1e-5),
                torque_nm: Vector3::new(1.0, -0.5, 0.25),
                lyapunov: 1e-6,
                joint_angles_rad: q,
                timing: Some(LoopTiming {
                    period_error_s: 2e-5,
                    compute_s: 1.5e-5,
                }),
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mechanism = RobotDescription::default_robot().mechanism();
    let mut group = c.benchmark_group("rerun");
    let batch_rows = rows(500);
    let rec = RecordingStreamBuilder::new("trident-bench")
        .buffered()
        .unwrap();
    rec.set_sink(Box::new(Discard));
    let mut batch = CycleBatch::new(mechanism, 500);
    group.throughput(Throughput::Elements(500));
    group.bench_function("sink_thread/batch_of_500_cycles", |b| {
        b.iter(|| {
            for r in &batch_rows {
                batch.push(r);
            }
            batch.send(&rec).unwrap();
        })
    });
    let file_rows = rows(10_000);
    let dir = tempfile::tempdir().unwrap();
    group.throughput(Throughput::Elements(10_000));
    group.sample_size(10);
    group.bench_function("to_file/10000_cycles", |b| {
        b.iter(|| {
            let rec = RecordingStreamBuilder::new("trident-bench")
                .save(dir.path().join("bench.rrd"))
                .unwrap();
            let mut batch = CycleBatch::new(mechanism, 500);
            for r in &file_rows {
                batch.push(r);
                if batch.is_full() {
                    batch.send(&rec).unwrap();
                }
            }
            batch.send(&rec).unwrap();
            rec.flush_blocking().unwrap();
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
