//! What the Foxglove feed and the MCAP writer cost per cycle, each on its own thread.
//!
//! - `state_json`: one cycle's `/trident/state` message (the run row as JSON).
//! - `scene_protobuf`: one cycle's `/trident/scene` message (`foxglove.SceneUpdate`).
//! - `mcap_cycle`: one cycle into an MCAP file in memory (state and scene, LZ4 chunks closed
//!   every 50 cycles as the recorder's 100 ms flush does; the fsync is not included).
//! - `fleet_batch_5`: a fleet bus batch of five cycles (10 ms at 2 ms), encoded, then decoded
//!   as the fleet page does (the Zenoh session's own work is in `scripts/fleet-bench`).
//!
//! `cargo bench -p trident --bench telemetry`; the live numbers beside the loop:
//! `scripts/foxglove-bench`.

use criterion::{Criterion, criterion_group, criterion_main};
use foxglove::Encode;
use nalgebra::{Vector2, Vector3};
use trident::fleet::wire::{BatchHeader, BatchWriter, decode_values};
use trident::run_row::RunRow;
use trident::telemetry::mcap_run::McapFile;
use trident::telemetry::scene::SceneBuilder;
use trident::telemetry::state;
use trident_control::{Mechanism, RobotDescription};
use trident_runtime::{Mode, Sample};

/// Cycles along the paper's circle, as the loop would publish them.
fn rows(n: usize, mechanism: &Mechanism) -> Vec<RunRow> {
    (0..n)
        .map(|k| {
            let t = k as f64 * 0.002;
            let p = Vector2::new(0.29 + 0.06 * (3.0 * t).sin(), 0.25 + 0.06 * (3.0 * t).cos());
            let q = mechanism
                .joint_angles(&p, None)
                .map_or(Vector3::zeros(), |a| a.active_rad);
            RunRow::from_sample(&Sample {
                seq: k as u64,
                time_s: t,
                mode: Mode::Running,
                position_m: p,
                reference_m: p + Vector2::new(1e-5, -2e-5),
                error_m: Vector2::new(1e-5, -2e-5),
                torque_nm: Vector3::new(0.5, -1.25, 2.0),
                joint_angles_rad: q,
                lyapunov: 1e-4,
                ..Sample::default()
            })
        })
        .collect()
}

fn telemetry(c: &mut Criterion) {
    let mechanism = RobotDescription::default_robot().mechanism();
    let rows = rows(1000, &mechanism);
    let scene = SceneBuilder::new(mechanism);
    let mut buf = Vec::with_capacity(2048);
    let mut k = 0;
    c.bench_function("state_json", |b| {
        b.iter(|| {
            k = (k + 1) % rows.len();
            state::encode(&rows[k], &mut buf);
            buf.len()
        })
    });
    c.bench_function("scene_protobuf", |b| {
        b.iter(|| {
            k = (k + 1) % rows.len();
            buf.clear();
            scene.cycle(&rows[k], 1).encode(&mut buf).unwrap();
            buf.len()
        })
    });
    c.bench_function("mcap_cycle", |b| {
        let mut file = McapFile::new(
            std::io::Cursor::new(Vec::with_capacity(64 << 20)),
            mechanism,
            4 << 20,
        )
        .unwrap();
        let mut ch = file.channels("").unwrap();
        b.iter(|| {
            k = (k + 1) % rows.len();
            file.cycle(&mut ch, &rows[k], k as u64).unwrap();
            if k % 50 == 0 {
                file.flush().unwrap();
            }
        })
    });
    c.bench_function("fleet_batch_5", |b| {
        let mut batch = BatchWriter::with_capacity(8);
        b.iter(|| {
            batch.clear();
            for _ in 0..5 {
                k = (k + 1) % rows.len();
                batch.push(&rows[k]);
            }
            let bytes = batch.finish(BatchHeader::default());
            let (_, values) = decode_values(bytes).unwrap();
            values.map(|v| v[7]).sum::<f64>()
        })
    });
}

criterion_group!(benches, telemetry);
criterion_main!(benches);
