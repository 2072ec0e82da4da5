//! How fast a recorded run replays (the target: at least 100× real time, a 60 s run in
//! under 0.6 s).
//!
//! The set-up records 60 s of the endless circle at 2 ms on the simulated paper plant (30 000
//! cycles) into an MCAP file the way the recorder writes a run: the live view's state and scene
//! channels beside the replay record (header, the loop's state, every cycle's inputs and
//! sample). Measured:
//! - `replay_60s_parse`: reading the replay record back from the file's bytes;
//! - `replay_60s_loop`: the 30 000 cycles through the loop's replica, every sample compared;
//! - `replay_60s_whole`: both, what `trident replay` does after reading the file.
//!
//! It prints the whole replay's real-time factor from its own timing as well.
//! `cargo bench -p trident --bench replay`.

use std::io::Cursor;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use trident::replay::{self, RunRecord, record};
use trident::run_row::RunRow;
use trident::telemetry::loop_record::{self, ReplayChannels, ReplayHeader, cbor};
use trident::telemetry::{self, mcap_run::McapFile};
use trident_control::{ControllerConfig, ControllerGains, PlantConfig, RobotDescription};
use trident_runtime::ring::Record;
use trident_runtime::{
    Command, LoopInput, ReadOutcome, Replica, RingReader, RuntimeConfig, Sample, SimRig,
    sim_rig::endless_circle,
};

const SECONDS: f64 = 60.0;

fn drain<T: Record>(reader: &mut RingReader<T>, out: &mut Vec<T>) {
    let mut r = T::default();
    while reader.next(&mut r) == ReadOutcome::Record {
        out.push(r);
    }
}

/// 60 s of the circle as a run's MCAP file.
fn recorded_run() -> Vec<u8> {
    let robot = RobotDescription::default_robot();
    let plant = PlantConfig::load("paper").expect("the paper plant");
    let mut rig = SimRig::new(
        &robot,
        &plant,
        RuntimeConfig::default(),
        ControllerConfig::new(ControllerGains::NCT_PAPER_1),
    )
    .expect("the rig");
    let feed = rig.handle.replay_feed();
    let mut input_reader = feed.inputs;
    let mut sample_reader = rig.handle.subscribe();
    let (mut inputs, mut samples): (Vec<LoopInput>, Vec<Sample>) = (Vec::new(), Vec::new());
    rig.command(Command::Enable).expect("enable");
    rig.stepper.run_for(0.1);
    rig.load(endless_circle(), true).expect("load");
    drain(&mut input_reader, &mut inputs);
    drain(&mut sample_reader, &mut samples);
    // The loop's state before the run's first cycle, from a replica (as the recorder's).
    let mut replica = Replica::new(feed.initial);
    for input in &inputs {
        replica
            .step(input, &mut |c| feed.journal.take(c.ticket), None)
            .expect("a cycle before the run");
    }
    let state = replica.state();
    let (first, before) = (state.next_cycle(), inputs.len());
    rig.command(Command::Start).expect("start");
    let chunk = 5.0;
    for _ in 0..(SECONDS / chunk) as usize {
        rig.stepper.run_for(chunk);
        drain(&mut input_reader, &mut inputs);
        drain(&mut sample_reader, &mut samples);
    }
    let mut file =
        McapFile::new(Cursor::new(Vec::new()), robot.mechanism(), 4 << 20).expect("an MCAP file");
    let mut channels = file.channels("").expect("channels");
    file.metadata(
        loop_record::HEADER_METADATA,
        ReplayHeader::new(first, "sim", None).to_metadata(),
    )
    .expect("metadata");
    file.attach(
        loop_record::LOOP_STATE_ATTACHMENT,
        "application/cbor",
        &cbor(&state).expect("CBOR"),
        0,
    )
    .expect("attachment");
    let mut replay_channels = ReplayChannels::add(&mut file).expect("replay channels");
    let anchor = telemetry::anchor_ns(&samples[before]);
    for (k, (input, sample)) in inputs[before..].iter().zip(&samples[before..]).enumerate() {
        let row = RunRow::from_sample(sample);
        let t = telemetry::log_time_ns(anchor, row.t);
        file.cycle(&mut channels, &row, t).expect("a cycle");
        replay_channels
            .cycle(&mut file, input, sample, &[], t)
            .expect("a replay cycle");
        if k % 50 == 49 {
            file.flush().expect("flush");
        }
    }
    file.finish().expect("finish").into_inner()
}

fn replayed(record: &RunRecord) -> u64 {
    let report = replay::replay(record, "bench", None, false, |_| {}).expect("replays");
    assert_eq!(report.mismatches, 0, "{report:?}");
    report.cycles
}

fn bench(c: &mut Criterion) {
    let bytes = recorded_run();
    let record = record::parse(&bytes, "bench").expect("a replay record");
    let cycles = record.cycles.len();
    let started = Instant::now();
    let record_again = record::parse(&bytes, "bench").expect("again");
    replayed(&record_again);
    let took = started.elapsed().as_secs_f64();
    eprintln!(
        "a {SECONDS} s run ({cycles} cycles, {:.1} MB of MCAP) replays in {:.3} s: {:.0}× real time",
        bytes.len() as f64 / 1e6,
        took,
        SECONDS / took
    );
    let mut g = c.benchmark_group("replay");
    g.sample_size(10);
    g.bench_function("replay_60s_parse", |b| {
        b.iter(|| record::parse(&bytes, "bench").expect("parse"))
    });
    g.bench_function("replay_60s_loop", |b| b.iter(|| replayed(&record)));
    g.bench_function("replay_60s_whole", |b| {
        b.iter(|| replayed(&record::parse(&bytes, "bench").expect("parse")))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
