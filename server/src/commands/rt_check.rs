//! `trident rt-check`: the real loop on the real clock against the simulated robot — holding,
//! then the paper's circle over and over — and the timing statistics it kept.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use serde::Serialize;
use trident_control::trajectory::{CirclePath, Trajectory};
use trident_control::{ControllerGains, PlantConfig};

use super::{CliError, load_robot};
use crate::station::{Station, StationError, StationOptions};
use trident_runtime::realtime::Grant;
use trident_runtime::sample::flags;
use trident_runtime::{
    self as runtime, Command, Event, EventKind, FaultKind, LoopCpu, ReadOutcome, RealtimeReport,
    RuntimeConfig, RuntimeHandle, StatsSnapshot,
};

/// `trident rt-check`.
#[derive(Debug, clap::Args)]
pub struct RtCheckArgs {
    /// Control period [µs] (250–10000).
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u32).range(250..=10_000))]
    pub period_us: u32,
    /// How long to run [s].
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Plant preset (ideal, frictionless, paper, asymmetric) or a plant TOML file.
    #[arg(long, default_value = "paper")]
    pub plant: String,
    /// SCHED_FIFO at this priority (1–99; default 80, asked for whenever the process runs).
    #[arg(long)]
    pub fifo_priority: Option<u8>,
    /// The loop in the normal scheduler, its memory not locked.
    #[arg(long, conflicts_with = "fifo_priority")]
    pub no_realtime: bool,
    /// The loop thread's CPU: auto (the last of two or more, every other thread kept off it),
    /// none, or a CPU number.
    #[arg(long, default_value = "auto")]
    pub cpu: LoopCpu,
    /// Let the other threads share the loop's CPU.
    #[arg(long)]
    pub shared_cpu: bool,
    /// Do not lock the process's memory (locked by default where permitted).
    #[arg(long)]
    pub no_lock_memory: bool,
    /// Hybrid wait: sleep to this long before each deadline, then spin [µs] (0: sleep all the
    /// way; only with a CPU of the loop's own).
    #[arg(long)]
    pub spin_margin_us: Option<u32>,
    /// Hold a CPU latency request on /dev/cpu_dma_latency [µs] (cyclictest holds 0 by default).
    #[arg(long)]
    pub cpu_dma_latency_us: Option<u32>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Robot description TOML (default: the shipped one).
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// The drive (--drive sim|ethercat, --interface IFACE); flags override the `[drive]` table
    /// of --config.
    #[command(flatten)]
    pub drive: super::drive::DriveFlags,
    /// A server configuration file whose `[drive]` table describes the EtherCAT axes.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run the rerun sink beside the loop (off, spawn, connect[=URL], save=FILE), to see what
    /// it costs the loop.
    #[arg(long, value_name = "TARGET")]
    pub rerun: Option<crate::viewer::RerunTarget>,
    /// Run the live Foxglove view beside the loop on HOST:PORT (port 0 picks one, printed on
    /// standard error), to see what it costs the loop.
    #[arg(long, value_name = "HOST:PORT")]
    pub foxglove: Option<String>,
    /// Run the recorder beside the loop, every circle a run (CSV and MCAP) into DIR.
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// Without the scope thread (the triggered scope and the flight recorder, on by default
    /// as in `serve`), to see what it costs the loop.
    #[arg(long)]
    pub no_scope: bool,
}

/// What `--json` prints.
#[derive(Debug, Serialize)]
pub struct RtCheckReport {
    /// The period [µs].
    pub period_us: u32,
    /// Wall time run [s].
    pub seconds: f64,
    /// The loop's counters and quantiles (cycles, overruns, missed deadlines, period error and
    /// compute time in µs).
    #[serde(flatten)]
    pub stats: StatsSnapshot,
    /// Circles completed.
    pub circles: u64,
    /// Faults the supervisor latched (each was reset and the run went on).
    pub faults: Vec<String>,
    /// What the OS granted the loop thread.
    pub realtime: RealtimeReport,
    /// The rerun sink beside the loop, when `--rerun` asked for one.
    pub rerun: Option<SinkReport>,
    /// The Foxglove feed beside the loop, when `--foxglove` asked for one.
    pub foxglove: Option<FoxgloveReport>,
    /// The recorder beside the loop, when `--record` asked for one.
    pub recorder: Option<RecorderReport>,
    /// The scope thread beside the loop (none with `--no-scope`).
    pub scope: Option<ScopeReport>,
    /// `sim` or `ethercat`.
    pub drive: String,
    /// The bus's frame counters and exchange times (EtherCAT only).
    pub bus: Option<runtime::BusSnapshot>,
}

/// What the rerun sink did during the check.
#[derive(Debug, Serialize)]
pub struct SinkReport {
    /// Where it sent.
    pub target: String,
    /// Cycles logged.
    pub cycles_logged: u64,
    /// Cycles not logged (ring overwrote them, or no viewer connected).
    pub cycles_dropped: u64,
    /// Batches sent.
    pub batches: u64,
    /// Sink-thread time per logged cycle: columns built and handed to the SDK [µs].
    pub sink_us_per_cycle: f64,
}

/// What the Foxglove feed did during the check.
#[derive(Debug, Serialize)]
pub struct FoxgloveReport {
    /// Where it listened.
    pub addr: String,
    /// Cycles sent to its clients.
    pub cycles_sent: u64,
    /// Cycles the ring overwrote before the feed read them.
    pub cycles_dropped: u64,
    /// Clients that connected.
    pub connections: u64,
    /// Feed-thread CPU time per cycle sent: reading, encoding, handing to the SDK [µs].
    pub feed_us_per_cycle: f64,
}

/// What the scope thread (the triggered scope and the flight recorder) did during the check.
#[derive(Debug, Serialize)]
pub struct ScopeReport {
    /// Cycles it processed (every cycle of the loop).
    pub cycles: u64,
    /// Its CPU time per cycle: reading the ring, the history, the triggers [µs].
    pub scope_us_per_cycle: f64,
    /// Windows it took (the flight recorder's on faults and e-stops).
    pub windows: u64,
    /// The history's memory bound [bytes].
    pub history_bytes: usize,
}

/// What the recorder did during the check.
#[derive(Debug, Serialize)]
pub struct RecorderReport {
    /// Runs recorded.
    pub runs: usize,
    /// Cycles written to MCAP files.
    pub mcap_cycles: u64,
    /// Recorder-thread CPU time per MCAP cycle, chunk compression and sync included [µs].
    pub mcap_us_per_cycle: f64,
    /// Write errors.
    pub write_errors: u64,
    /// Cycles the recorder's replica of the loop replayed.
    pub replay_cycles: u64,
    /// Of them, whose sample differed from the loop's (0: every cycle replays).
    pub replay_mismatches: u64,
    /// Recorder-thread CPU time per cycle stepping the replica [µs].
    pub replay_us_per_cycle: f64,
}

/// Follow the events; count completed circles and latched faults (in the words of `drive`,
/// which explains its own: the simulated drive's watchdog is a host stall).
fn scan_events(
    events: &mut runtime::RingReader<Event>,
    drive: &runtime::DriveMonitor,
    circles: &mut u64,
    faults: &mut Vec<String>,
) {
    let mut e = Event::default();
    while events.next(&mut e) == ReadOutcome::Record {
        match e.kind {
            EventKind::TrajectoryDone { .. } => *circles += 1,
            EventKind::Fault { kind, detail, .. } => faults.push(format!(
                "{} at {:.3} s ({})",
                kind.name(),
                e.time_s,
                drive.describe_fault(kind, detail)
            )),
            _ => {}
        }
    }
}

/// Get the robot moving again after a fault: reset, enable, start the circle.
fn recover(handle: &RuntimeHandle) -> Result<(), runtime::CommandError> {
    let t = runtime::ANSWER_TIMEOUT;
    handle.command(Command::Reset, t)?;
    handle.command(Command::Enable, t)?;
    let deadline = Instant::now() + Duration::from_secs(1);
    while handle
        .latest()
        .is_none_or(|s| s.mode != runtime::Mode::Enabled)
    {
        if Instant::now() > deadline {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    handle.load(Trajectory::Circle(CirclePath::paper()), true)?;
    Ok(())
}

/// Run the command.
pub fn run(args: &RtCheckArgs) -> Result<(), CliError> {
    crate::logging::init(crate::logging::LogFormat::Human);
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        return Err(CliError::bad(format!(
            "--seconds must be positive, got {}",
            args.seconds
        )));
    }
    let robot = load_robot(args.robot.as_ref())?;
    let plant = PlantConfig::load(&args.plant).map_err(CliError::bad)?;
    let mut config = RuntimeConfig {
        period_s: args.period_us as f64 * 1e-6,
        ..RuntimeConfig::default()
    };
    if let Some(p) = args.fifo_priority {
        config.realtime.fifo_priority = Some(p);
    }
    config.realtime.cpu = args.cpu;
    config.realtime.exclusive_cpu = !args.shared_cpu;
    config.realtime.lock_memory = !args.no_lock_memory;
    if let Some(margin) = args.spin_margin_us {
        config.realtime.spin_margin_us = margin;
    }
    config.realtime.cpu_dma_latency_us = args.cpu_dma_latency_us;
    if args.no_realtime {
        config.realtime = config.realtime.without_realtime();
    }
    // Before the threads that should stay off the loop's CPU (the rerun sink's, the bus's).
    runtime::realtime::partition(&mut config.realtime);
    config
        .validate()
        .map_err(|e| CliError::bad(format!("--period-us / --fifo-priority: {e}")))?;
    let drive = match &args.config {
        Some(path) => {
            crate::config::ServerConfig::from_file(path)
                .map_err(CliError::bad)?
                .drive
        }
        None => trident_ethercat::DriveConfig::default(),
    };
    // The station `serve` runs, with what this check asks for beside the loop: the rerun sink,
    // the Foxglove feed (on a small runtime of its own, as the server's would be) and the
    // recorder, each on request.
    let mut server = crate::config::ServerConfig {
        runtime: config,
        drive,
        ..Default::default()
    };
    args.drive.apply(&mut server.drive);
    server.rerun.target = args
        .rerun
        .clone()
        .unwrap_or(crate::viewer::RerunTarget::Off);
    match &args.foxglove {
        Some(listen) => server.foxglove.listen = listen.clone(),
        None => server.foxglove.off = true,
    }
    if let Some(dir) = &args.record {
        server.runs_dir = dir.clone();
    }
    server.scope.off = args.no_scope;
    server.recorder.min_free_bytes = 0;
    server.recorder.max_runs = 0;
    server.recorder.max_total_bytes = 0;
    let work = match &args.foxglove {
        Some(_) => Some(
            tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .enable_all()
                .build()?,
        ),
        None => None,
    };
    let station = Station::start(
        server,
        StationOptions {
            record: args.record.is_some(),
            recorded_configuration: serde_json::json!({"rt_check": true}),
            gains: Some(ControllerGains::NCT_PAPER_1),
            work: work.as_ref().map(|w| w.handle().clone()),
            plant: Some(plant),
            robot: Some(robot),
        },
    )
    .map_err(|e| match (&args.record, e) {
        (Some(dir), StationError::Config(reason)) if reason.starts_with("runs directory") => {
            CliError::bad(format!("--record {}: {reason}", dir.display()))
        }
        (_, e) => e.into(),
    })?;
    let handle = station.runtime.clone();
    let mut events = handle.subscribe_events();
    let drive = handle.drive_monitor().clone();
    if let (Some(listen), None) = (&args.foxglove, station.foxglove_addr) {
        station.stop();
        return Err(CliError::bad(format!("--foxglove {listen}: cannot listen")));
    }
    let realtime = station.realtime.clone();
    if !args.json {
        println!("loop thread: {realtime}");
    }
    if let Some(addr) = station.foxglove_addr {
        eprintln!("foxglove: ws://{addr}");
    }
    let started = Instant::now();
    let total = Duration::from_secs_f64(args.seconds);
    let failure = |e: runtime::CommandError| CliError::Failure(anyhow::anyhow!("{e}"));
    let t = runtime::ANSWER_TIMEOUT;
    handle.command(Command::Enable, t).map_err(failure)?;
    // Hold for a tenth of the run (at most a second), then circles.
    std::thread::sleep((total / 10).min(Duration::from_secs(1)));
    handle
        .load(Trajectory::Circle(CirclePath::paper()), true)
        .map_err(failure)?;
    let (mut circles, mut faults) = (0, Vec::new());
    let mut progress = super::progress::Progress::new("rt-check");
    let mut shown_at = Instant::now();
    while started.elapsed() < total {
        scan_events(&mut events, &drive, &mut circles, &mut faults);
        if progress.is_on() && shown_at.elapsed() >= Duration::from_millis(250) {
            shown_at = Instant::now();
            let s = handle.stats();
            progress.advance(
                started.elapsed().as_secs_f64() / args.seconds,
                &format!(
                    "{:.1} / {:.1} s, {} cycles, {} overruns, {circles} circles, {} faults",
                    started.elapsed().as_secs_f64(),
                    args.seconds,
                    s.cycles,
                    s.overruns,
                    faults.len()
                ),
            );
        }
        let latest = handle.latest();
        match latest.map(|s| (s.mode, s.fault, s.flags & flags::TORQUE_ON != 0)) {
            // The circle ends where it starts, so it can go again at once: a finished
            // trajectory is loaded again (from where the robot holds) to start it.
            Some((runtime::Mode::Enabled, _, _)) if handle.command(Command::Start, t).is_err() => {
                let _ = handle.load(Trajectory::Circle(CirclePath::paper()), true);
                let _ = handle.command(Command::Start, t);
            }
            // After a fault (and its controlled stop, if any): reset and go on measuring.
            Some((runtime::Mode::Fault, kind, false)) if kind != FaultKind::None => {
                recover(&handle).map_err(failure)?;
            }
            _ => {}
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    progress.finish();
    let seconds = started.elapsed().as_secs_f64();
    let (foxglove_stats, recorder_health, rerun_stats) = (
        station.foxglove.clone(),
        station.recorder.clone(),
        station.viewer.clone(),
    );
    let foxglove_addr = station.foxglove_addr;
    let captures = station.captures.clone();
    // The measured window ends here: the station's stop (a controlled stop of the circling
    // robot, then torque off) is not part of it. The loop thread's OS usage is known only once
    // the thread has ended, so that one figure includes the stop.
    let window = handle.stats();
    let last: StatsSnapshot = station.stop().unwrap_or_default();
    let stats = StatsSnapshot {
        thread_usage: last.thread_usage,
        ..window
    };
    if let Some(work) = work {
        work.shutdown_timeout(Duration::from_secs(1));
    }
    scan_events(&mut events, &drive, &mut circles, &mut faults);
    let foxglove = foxglove_stats.zip(foxglove_addr).map(|(s, addr)| {
        let sent = s.cycles_sent.load(Ordering::Relaxed);
        FoxgloveReport {
            addr: addr.to_string(),
            cycles_sent: sent,
            cycles_dropped: s.cycles_dropped.load(Ordering::Relaxed),
            connections: s.connections.load(Ordering::Relaxed),
            feed_us_per_cycle: s.send_ns.load(Ordering::Relaxed) as f64 * 1e-3 / sent.max(1) as f64,
        }
    });
    let recorder = args.record.as_ref().map(|_| {
        let h = &recorder_health;
        let cycles = h.mcap_cycles.load(Ordering::Relaxed);
        RecorderReport {
            runs: station.runs.list().len(),
            mcap_cycles: cycles,
            mcap_us_per_cycle: h.mcap_write_ns.load(Ordering::Relaxed) as f64 * 1e-3
                / cycles.max(1) as f64,
            write_errors: h.write_errors.load(Ordering::Relaxed),
            replay_cycles: h.replay_cycles.load(Ordering::Relaxed),
            replay_mismatches: h.replay_mismatches.load(Ordering::Relaxed),
            replay_us_per_cycle: h.replay_ns.load(Ordering::Relaxed) as f64 * 1e-3
                / h.replay_cycles.load(Ordering::Relaxed).max(1) as f64,
        }
    });
    let scope = captures.map(|book| {
        let cycles = book.stats.cycles.load(Ordering::Relaxed);
        ScopeReport {
            cycles,
            scope_us_per_cycle: book.stats.cpu_ns.load(Ordering::Relaxed) as f64 * 1e-3
                / cycles.max(1) as f64,
            windows: book.stats.windows.load(Ordering::Relaxed),
            history_bytes: book.history_bytes(),
        }
    });
    let rerun = rerun_stats.map(|s| {
        let logged = s.cycles_logged.load(Ordering::Relaxed);
        SinkReport {
            target: args
                .rerun
                .as_ref()
                .map(|t| t.to_string())
                .unwrap_or_default(),
            cycles_logged: logged,
            cycles_dropped: s.cycles_dropped.load(Ordering::Relaxed),
            batches: s.batches.load(Ordering::Relaxed),
            sink_us_per_cycle: s.send_ns.load(Ordering::Relaxed) as f64 * 1e-3
                / logged.max(1) as f64,
        }
    });
    let report = RtCheckReport {
        period_us: args.period_us,
        seconds,
        stats,
        circles,
        faults,
        realtime,
        rerun,
        foxglove,
        recorder,
        scope,
        drive: handle.drive_info().kind.to_string(),
        bus: handle
            .drive_monitor()
            .has_bus()
            .then(|| handle.drive_monitor().bus.snapshot()),
    };
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&report).map_err(|e| CliError::Failure(e.into()))?
        );
    } else {
        print_table(&report);
    }
    Ok(())
}

fn print_table(r: &RtCheckReport) {
    println!(
        "period {} µs, {:.1} s: {} cycles, {} overruns ({} missed deadlines, longest run {}), {} circles",
        r.period_us,
        r.seconds,
        r.stats.cycles,
        r.stats.overruns,
        r.stats.missed_deadlines,
        r.stats.max_consecutive_overruns,
        r.circles
    );
    println!(
        "{:<18} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "[µs]", "p50", "p99", "p99.9", "max", "mean"
    );
    let stages = trident_runtime::Stage::ALL
        .map(|stage| (format!("  {}", stage.name()), r.stats.stages_us.get(stage)));
    for (name, q) in [
        ("period error".to_string(), &r.stats.period_error_us),
        ("compute".to_string(), &r.stats.compute_us),
    ]
    .into_iter()
    .chain(stages)
    {
        println!(
            "{name:<18} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
            q.p50, q.p99, q.p999, q.max, q.mean
        );
    }
    if let Some(b) = &r.bus {
        println!(
            "bus: {} exchanges, {} working-counter errors, {} lost, {} not in OP; exchange mean {:.1} µs, max {:.1} µs",
            b.frames,
            b.working_counter_errors,
            b.lost_frames,
            b.state_errors,
            b.exchange_s_sum / b.frames.max(1) as f64 * 1e6,
            b.exchange_s_max * 1e6
        );
    }
    for f in &r.faults {
        println!("fault: {f}");
    }
    if let Some(s) = &r.rerun {
        println!(
            "rerun {}: {} cycles logged, {} dropped, {} batches, {:.2} µs per cycle on the sink thread",
            s.target, s.cycles_logged, s.cycles_dropped, s.batches, s.sink_us_per_cycle
        );
    }
    if let Some(f) = &r.foxglove {
        println!(
            "foxglove ws://{}: {} cycles sent, {} dropped, {} clients, {:.2} µs per cycle on the feed thread",
            f.addr, f.cycles_sent, f.cycles_dropped, f.connections, f.feed_us_per_cycle
        );
    }
    if let Some(r) = &r.recorder {
        println!(
            "recorder: {} runs, {} MCAP cycles, {:.2} µs per cycle on the recorder thread (MCAP), {} write errors",
            r.runs, r.mcap_cycles, r.mcap_us_per_cycle, r.write_errors
        );
        println!(
            "recorder's replica of the loop: {} cycles replayed, {} mismatches, {:.2} µs per cycle",
            r.replay_cycles, r.replay_mismatches, r.replay_us_per_cycle
        );
    }
    if let Some(s) = &r.scope {
        println!(
            "scope: {} cycles, {:.2} µs per cycle on the scope thread, {} windows, history {} bytes",
            s.cycles, s.scope_us_per_cycle, s.windows, s.history_bytes
        );
    }
    if matches!(r.realtime.fifo, Grant::Refused(_)) {
        println!("note: running without SCHED_FIFO; expect larger period errors");
    }
}
