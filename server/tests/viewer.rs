//! The rerun sink beside the loop, on a virtual clock: it never changes what the loop does (an
//! unreachable viewer, a file), and it logs every cycle it is given.
#![cfg(feature = "rerun")]

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use trident::config::RerunConfig;
use trident::recording::Registry;
use trident::viewer::RerunTarget;
use trident::viewer::sink::RerunSink;
use trident_control::ControllerGains;
use trident_control::trajectory::{CirclePath, Trajectory};
use trident_runtime::{Answer, Command, Mode, ReadOutcome, RingReader, Sample, SimRig, Stepper};

/// The paper's circle from enable to its end, every sample, with or without a sink.
fn paper_circle(
    sink: Option<RerunConfig>,
) -> (Vec<Sample>, u64, Option<Arc<trident::viewer::SinkStats>>) {
    let SimRig {
        handle,
        mut stepper,
        ..
    } = SimRig::paper(ControllerGains::NCT_PAPER_1);
    let mut reader: RingReader<Sample> = handle.subscribe();
    let sink = sink.map(|settings| {
        RerunSink::for_runtime(settings, &handle, Arc::new(Registry::default())).unwrap()
    });
    let mut samples = Vec::new();
    let mut step = |stepper: &mut Stepper, n: usize, samples: &mut Vec<Sample>| {
        stepper.run(n);
        let mut s = Sample::default();
        while reader.next(&mut s) == ReadOutcome::Record {
            samples.push(s);
        }
    };
    let mut command = |stepper: &mut Stepper, c: Command, samples: &mut Vec<Sample>| {
        let pending = handle.send(c).unwrap();
        step(stepper, 1, samples);
        pending.try_answer().expect("answered")
    };
    assert_eq!(
        command(&mut stepper, Command::Enable, &mut samples),
        Answer::Accepted(0)
    );
    stepper.run(50);
    let planned = handle
        .plan(Trajectory::Circle(CirclePath::paper()), true)
        .unwrap();
    let load = Command::Load(Box::new(planned.loaded));
    assert!(matches!(
        command(&mut stepper, load, &mut samples),
        Answer::Accepted(_)
    ));
    assert!(matches!(
        command(&mut stepper, Command::Start, &mut samples),
        Answer::Accepted(_)
    ));
    stepper.run(3000);
    let mut s = Sample::default();
    while reader.next(&mut s) == ReadOutcome::Record {
        samples.push(s);
    }
    assert_eq!(
        samples.last().unwrap().mode,
        Mode::Enabled,
        "the circle ended"
    );
    assert_eq!(reader.lost(), 0);
    let stats = handle.stats();
    let sink_stats = sink.map(|s| {
        let stats = s.stats();
        s.finish();
        stats
    });
    (samples, stats.overruns, sink_stats)
}

fn unused_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

#[test]
fn an_unreachable_viewer_changes_nothing_in_the_loop() {
    let (plain, plain_overruns, _) = paper_circle(None);
    let url = format!("rerun+http://127.0.0.1:{}/proxy", unused_port());
    let started = Instant::now();
    let (with_sink, overruns, stats) = paper_circle(Some(RerunConfig {
        target: RerunTarget::Connect { url },
        retry_interval_s: 0.2,
        ..RerunConfig::default()
    }));
    assert!(plain.iter().any(|s| s.mode == Mode::Running));
    assert_eq!(with_sink.len(), plain.len());
    // Bit for bit the same cycles: the sink is only ever a reader of the ring.
    for (a, b) in plain.iter().zip(&with_sink) {
        assert_eq!(a, b, "cycle {}", a.seq);
    }
    assert_eq!(overruns, plain_overruns);
    let stats = stats.unwrap();
    assert_eq!(stats.cycles_logged.load(Ordering::Relaxed), 0);
    assert!(stats.cycles_dropped.load(Ordering::Relaxed) > 0);
    assert!(!stats.connected.load(Ordering::Relaxed));
    // Shutting the sink down does not wait for the absent viewer.
    assert!(started.elapsed() < Duration::from_secs(20));
}

#[test]
fn a_file_sink_logs_every_cycle_it_is_given() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("circle.rrd");
    let (samples, _, stats) = paper_circle(Some(RerunConfig {
        target: RerunTarget::Save { path: path.clone() },
        batch_cycles: 64,
        ..RerunConfig::default()
    }));
    let stats = stats.unwrap();
    assert_eq!(
        stats.cycles_logged.load(Ordering::Relaxed),
        samples.len() as u64
    );
    assert_eq!(stats.cycles_dropped.load(Ordering::Relaxed), 0);
    assert!(stats.batches.load(Ordering::Relaxed) >= samples.len() as u64 / 64);
    assert!(
        stats.events_logged.load(Ordering::Relaxed) >= 3,
        "mode changes and the load"
    );
    let bytes = std::fs::read(&path).unwrap();
    assert!(bytes.len() > 10_000, "{} bytes", bytes.len());
    assert_eq!(&bytes[..4], b"RRF2", "an rrd file");
}
