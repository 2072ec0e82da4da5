//! `trident rt-check`: the real loop on the real clock against the simulated robot — holding,
//! then the paper's circle over and over — and the timing statistics it kept.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use serde::Serialize;
use trident_control::trajectory::{CirclePath, Trajectory};
use trident_control::{ControllerConfig, ControllerGains, PlantConfig};

use super::{CliError, load_robot};
use crate::viewer::sink::RerunSink;
use trident_runtime::realtime::Grant;
use trident_runtime::sample::flags;
use trident_runtime::{
    self as runtime, Command, Event, EventKind, FaultKind, LoopCpu, MonotonicClock, ReadOutcome,
    RealtimeReport, Runtime, RuntimeConfig, RuntimeHandle, StatsSnapshot,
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
    /// Plant preset (ideal, frictionless, paper) or a plant TOML file.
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
}

/// Follow the events; count completed circles and latched faults.
fn scan_events(
    events: &mut runtime::RingReader<Event>,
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
                kind.describe_detail(detail)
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

/// The rerun sink `--rerun` asks for, reading the rings from the loop's first cycle.
fn start_sink(
    args: &RtCheckArgs,
    handle: &RuntimeHandle,
) -> Result<Option<(String, RerunSink)>, CliError> {
    let target = match &args.rerun {
        None | Some(crate::viewer::RerunTarget::Off) => return Ok(None),
        Some(t) => t.clone(),
    };
    let settings = crate::config::RerunConfig {
        target: target.clone(),
        ..Default::default()
    };
    let sink = RerunSink::for_runtime(settings, handle, Default::default())
        .map_err(|e| CliError::bad(e.0))?;
    Ok(Some((target.to_string(), sink)))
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
    let mut drive_config = match &args.config {
        Some(path) => {
            crate::config::ServerConfig::from_file(path)
                .map_err(CliError::bad)?
                .drive
        }
        None => trident_ethercat::DriveConfig::default(),
    };
    args.drive.apply(&mut drive_config);
    let (drive, _) = super::drive::open_drive(&drive_config, &robot, &plant, &config)?;
    let (control_loop, handle) = runtime::build(
        config,
        &robot,
        drive,
        ControllerConfig::new(ControllerGains::NCT_PAPER_1),
    )
    .map_err(CliError::bad)?;
    let mut events = handle.subscribe_events();
    let sink = start_sink(args, &handle)?;
    let registry = std::sync::Arc::new(crate::recording::Registry::default());
    let recorder = match &args.record {
        None => None,
        Some(dir) => {
            let index = std::sync::Arc::new(crate::recording::RunIndex::load(dir));
            let settings = crate::recording::RecorderSettings {
                flush_interval_s: crate::config::RecorderConfig::default().flush_interval_s,
                configuration: serde_json::json!({"rt_check": true}),
                events: None,
                min_free_bytes: 0,
                max_runs: 0,
                mcap: Some(crate::recording::McapContext {
                    robot: robot.clone(),
                    period_s: handle.config().period_s,
                    outline_m: handle.workspace_outline().to_vec(),
                }),
            };
            Some((
                index.clone(),
                crate::recording::Recorder::spawn(
                    handle.subscribe(),
                    Some(handle.subscribe_events()),
                    settings,
                    registry.clone(),
                    index,
                )
                .map_err(|e| CliError::bad(format!("--record {}: {e}", dir.display())))?,
            ))
        }
    };
    let foxglove_readers = args
        .foxglove
        .as_ref()
        .map(|_| crate::foxglove::FeedReaders::new(&handle));
    let runtime =
        Runtime::spawn(control_loop, handle.clone(), MonotonicClock).map_err(CliError::bad)?;
    let realtime = runtime.realtime().clone();
    if !args.json {
        println!("loop thread: {realtime}");
    }
    // The Foxglove server's tasks on a small runtime of their own (as the server's would be).
    let foxglove = match (&args.foxglove, foxglove_readers) {
        (Some(listen), Some(readers)) => {
            let work = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .enable_all()
                .build()?;
            let feed = crate::foxglove::FoxgloveFeed::start(
                listen,
                crate::config::FoxgloveConfig::default().backlog_messages,
                work.handle(),
                readers,
                &handle,
                &robot,
                registry.clone(),
            )
            .map_err(|e| CliError::bad(e.to_string()))?;
            eprintln!("foxglove: ws://{}", feed.local_addr());
            Some((work, feed))
        }
        _ => None,
    };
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
        scan_events(&mut events, &mut circles, &mut faults);
        if progress.is_on() && shown_at.elapsed() >= Duration::from_millis(250) {
            shown_at = Instant::now();
            let s = handle.stats();
            progress.update(&format!(
                "{:.1} / {:.1} s, {} cycles, {} overruns, {circles} circles, {} faults",
                started.elapsed().as_secs_f64(),
                args.seconds,
                s.cycles,
                s.overruns,
                faults.len()
            ));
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
    let stats: StatsSnapshot = runtime.shutdown();
    scan_events(&mut events, &mut circles, &mut faults);
    let foxglove = foxglove.map(|(work, feed)| {
        let s = feed.stats();
        let addr = feed.local_addr().to_string();
        feed.finish();
        work.shutdown_timeout(Duration::from_secs(1));
        let sent = s.cycles_sent.load(Ordering::Relaxed);
        FoxgloveReport {
            addr,
            cycles_sent: sent,
            cycles_dropped: s.cycles_dropped.load(Ordering::Relaxed),
            connections: s.connections.load(Ordering::Relaxed),
            feed_us_per_cycle: s.send_ns.load(Ordering::Relaxed) as f64 * 1e-3 / sent.max(1) as f64,
        }
    });
    let recorder = recorder.map(|(index, recorder)| {
        let h = recorder.health();
        recorder.finish();
        let cycles = h.mcap_cycles.load(Ordering::Relaxed);
        RecorderReport {
            runs: index.list().len(),
            mcap_cycles: cycles,
            mcap_us_per_cycle: h.mcap_write_ns.load(Ordering::Relaxed) as f64 * 1e-3
                / cycles.max(1) as f64,
            write_errors: h.write_errors.load(Ordering::Relaxed),
        }
    });
    let rerun = sink.map(|(target, sink)| {
        let s = sink.stats();
        sink.finish();
        let logged = s.cycles_logged.load(Ordering::Relaxed);
        SinkReport {
            target,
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
    }
    if matches!(r.realtime.fifo, Grant::Refused(_)) {
        println!("note: running without SCHED_FIFO; expect larger period errors");
    }
}
