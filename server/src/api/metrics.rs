//! `/metrics` in the Prometheus text format.

use std::fmt::Write;
use std::sync::atomic::Ordering;

use super::AppState;
use trident_runtime::timing::Histogram;
use trident_runtime::{FaultKind, Mode};

/// Bucket bounds of the loop histograms [s].
const BOUNDS_S: [f64; 14] = [
    1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 1e-1, 1.0,
];

fn histogram(out: &mut String, name: &str, help: &str, h: &Histogram) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} histogram");
    for le in BOUNDS_S {
        let _ = writeln!(
            out,
            "{name}_bucket{{le=\"{le}\"}} {}",
            h.cumulative_at((le * 1e9) as u64)
        );
    }
    let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {}", h.count());
    let _ = writeln!(out, "{name}_sum {}", h.sum_ns() as f64 * 1e-9);
    let _ = writeln!(out, "{name}_count {}", h.count());
}

fn scalar(out: &mut String, name: &str, kind: &str, help: &str, value: impl std::fmt::Display) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
    let _ = writeln!(out, "{name} {value}");
}

/// The fieldbus: exchanges, their errors, and the exchange-time histogram.
fn bus_metrics(out: &mut String, b: &trident_runtime::BusSnapshot) {
    for (name, help, value) in [
        (
            "trident_bus_frames_total",
            "Process-data exchanges attempted.",
            b.frames,
        ),
        (
            "trident_bus_working_counter_errors_total",
            "Exchanges that came back with the wrong working counter.",
            b.working_counter_errors,
        ),
        (
            "trident_bus_lost_frames_total",
            "Exchanges that did not come back in time.",
            b.lost_frames,
        ),
        (
            "trident_bus_late_frames_total",
            "Frames that came back after their exchange had timed out.",
            b.late_frames,
        ),
        (
            "trident_bus_state_errors_total",
            "Exchanges in which a drive was not in OP.",
            b.state_errors,
        ),
    ] {
        scalar(out, name, "counter", help, value);
    }
    let name = "trident_bus_exchange_seconds";
    let _ = writeln!(
        out,
        "# HELP {name} Time of one process-data exchange (frame out and back)."
    );
    let _ = writeln!(out, "# TYPE {name} histogram");
    let mut cumulative = 0;
    for (i, n) in b.exchange_buckets.iter().enumerate() {
        cumulative += n;
        match trident_runtime::drive_monitor::EXCHANGE_BUCKETS_US.get(i) {
            Some(us) => {
                let _ = writeln!(
                    out,
                    "{name}_bucket{{le=\"{}\"}} {cumulative}",
                    *us as f64 * 1e-6
                );
            }
            None => {
                let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {cumulative}");
            }
        }
    }
    let _ = writeln!(out, "{name}_sum {}", b.exchange_s_sum);
    let _ = writeln!(out, "{name}_count {cumulative}");
}

/// The whole exposition.
pub fn render(state: &AppState) -> String {
    let mut out = String::with_capacity(8192);
    let stats = state.station.runtime.loop_stats();
    histogram(
        &mut out,
        "trident_loop_period_error_seconds",
        "Cycle start minus its deadline.",
        &stats.period_error,
    );
    histogram(
        &mut out,
        "trident_loop_compute_seconds",
        "Time from cycle start to the end of its publish.",
        &stats.compute,
    );
    let snap = state.station.runtime.stats();
    scalar(
        &mut out,
        "trident_loop_cycles_total",
        "counter",
        "Cycles run.",
        snap.cycles,
    );
    scalar(
        &mut out,
        "trident_loop_overruns_total",
        "counter",
        "Cycles that ended after the next deadline.",
        snap.overruns,
    );
    scalar(
        &mut out,
        "trident_loop_missed_deadlines_total",
        "counter",
        "Deadlines skipped.",
        snap.missed_deadlines,
    );
    let _ = writeln!(
        out,
        "# HELP trident_drive_errors_total Failed drive calls, by call (read, write, request)."
    );
    let _ = writeln!(out, "# TYPE trident_drive_errors_total counter");
    for (call, n) in [
        ("read", snap.drive_read_errors),
        ("write", snap.drive_write_errors),
        ("request", snap.drive_request_errors),
    ] {
        let _ = writeln!(out, "trident_drive_errors_total{{call=\"{call}\"}} {n}");
    }
    let monitor = state.station.runtime.drive_monitor();
    if monitor.has_bus() {
        bus_metrics(&mut out, &monitor.bus.snapshot());
    }
    let c = &state.connections;
    let load = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
    for (name, kind, help, value) in [
        (
            "trident_connections_accepted_total",
            "counter",
            "Connections accepted.",
            load(&c.accepted),
        ),
        (
            "trident_connections_refused_total",
            "counter",
            "Connections closed at once: over every cap and the stop reserve, with no connection without a token to evict.",
            load(&c.refused),
        ),
        (
            "trident_connections_evicted_total",
            "counter",
            "Connections that never showed a valid token, closed to make room for a newcomer (stop only).",
            load(&c.evicted),
        ),
        (
            "trident_connections_reserve_total",
            "counter",
            "Connections over a cap served only to stop or e-stop.",
            load(&c.reserve_admitted),
        ),
        (
            "trident_connections_idle_closed_total",
            "counter",
            "Connections closed after moving no byte for the idle timeout.",
            load(&c.idle_closed),
        ),
        (
            "trident_connections_tls_failed_total",
            "counter",
            "TLS handshakes that failed or timed out (plain HTTP to the TLS port included).",
            load(&c.tls_failed),
        ),
        (
            "trident_connections_accept_errors_total",
            "counter",
            "Failed accepts (e.g. out of file descriptors).",
            load(&c.accept_errors),
        ),
        (
            "trident_connections_open",
            "gauge",
            "Connections open now, served in full.",
            load(&c.open_full),
        ),
        (
            "trident_connections_reserve_open",
            "gauge",
            "Connections open now that may only stop or e-stop.",
            load(&c.open_reserve),
        ),
        (
            "trident_jobs_running",
            "gauge",
            "CPU and file jobs (previews, snapshots, run files) running now.",
            state.pool.running() as u64,
        ),
        (
            "trident_jobs_admitted",
            "gauge",
            "CPU and file jobs running or waiting now.",
            state.pool.admitted() as u64,
        ),
    ] {
        scalar(&mut out, name, kind, help, value);
    }
    let r = &state.station.recorder;
    for (name, help, value) in [
        (
            "trident_recorder_write_errors_total",
            "Recorder writes that failed (rows, flushes, manifests, run folders).",
            load(&r.write_errors),
        ),
        (
            "trident_recorder_runs_failed_total",
            "Runs not recorded whole (a failed write, or no room to start).",
            load(&r.runs_failed),
        ),
        (
            "trident_recorder_samples_not_recorded_total",
            "Samples of failed or unrecorded runs that were not written.",
            load(&r.samples_not_recorded),
        ),
        (
            "trident_recorder_runs_pruned_total",
            "Old runs deleted to keep recorder.max_runs and recorder.max_total_bytes.",
            load(&r.runs_pruned),
        ),
        (
            "trident_recorder_replay_cycles_total",
            "Cycles the recorder's replica of the loop replayed and compared with the loop's.",
            load(&r.replay_cycles),
        ),
        (
            "trident_recorder_replay_mismatches_total",
            "Replayed cycles whose sample differed from the loop's (0: every cycle replays).",
            load(&r.replay_mismatches),
        ),
    ] {
        scalar(&mut out, name, "counter", help, value);
    }
    if let Some(free) = crate::recording::free_bytes(state.station.runs.dir()) {
        scalar(
            &mut out,
            "trident_recorder_free_bytes",
            "gauge",
            "Free space in the runs directory's file system.",
            free,
        );
    }
    if let Some(book) = &state.station.captures {
        let c = &book.stats;
        for (name, help, value) in [
            (
                "trident_scope_cycles_total",
                "Cycles the scope thread read (every cycle of the loop).",
                load(&c.cycles),
            ),
            (
                "trident_scope_cpu_ns_total",
                "The scope thread's CPU time [ns] (divide by the cycles: its cost per cycle).",
                load(&c.cpu_ns),
            ),
            (
                "trident_scope_windows_total",
                "Capture windows completed (the flight recorder's on faults and e-stops too).",
                load(&c.windows),
            ),
            (
                "trident_scope_store_errors_total",
                "Capture windows that could not be stored.",
                load(&c.store_errors),
            ),
        ] {
            scalar(&mut out, name, "counter", help, value);
        }
    }
    scalar(
        &mut out,
        "trident_recorder_alarm",
        "gauge",
        "1 while runs are not being recorded whole.",
        u8::from(r.alarm().is_some()),
    );
    let latest = state.station.runtime.latest();
    let _ = writeln!(
        out,
        "# HELP trident_mode The supervisor's mode (1 for the current one)."
    );
    let _ = writeln!(out, "# TYPE trident_mode gauge");
    for m in Mode::ALL {
        let v = u8::from(latest.is_some_and(|s| s.mode == m));
        let _ = writeln!(out, "trident_mode{{mode=\"{}\"}} {v}", m.name());
    }
    let _ = writeln!(out, "# HELP trident_faults_total Faults latched, by kind.");
    let _ = writeln!(out, "# TYPE trident_faults_total counter");
    let faults = state
        .station
        .fault_counts
        .lock()
        .map(|f| f.clone())
        .unwrap_or_default();
    for k in FaultKind::ALL.iter().skip(1) {
        let _ = writeln!(
            out,
            "trident_faults_total{{kind=\"{}\"}} {}",
            k.name(),
            faults.get(k.name()).copied().unwrap_or(0)
        );
    }
    let _ = writeln!(
        out,
        "# HELP trident_tracking_error_meters Tracking error of the latest cycle."
    );
    let _ = writeln!(out, "# TYPE trident_tracking_error_meters gauge");
    let e = latest.map(|s| s.error_m).unwrap_or_default();
    let _ = writeln!(out, "trident_tracking_error_meters{{axis=\"x\"}} {}", e.x);
    let _ = writeln!(out, "trident_tracking_error_meters{{axis=\"y\"}} {}", e.y);
    scalar(
        &mut out,
        "trident_stream_clients",
        "gauge",
        "WebSocket stream clients connected.",
        state.counters.stream_clients.load(Ordering::Relaxed),
    );
    scalar(
        &mut out,
        "trident_stream_dropped_frames_total",
        "counter",
        "Frames dropped for slow stream clients.",
        state.counters.stream_dropped_frames.load(Ordering::Relaxed),
    );
    if let Some(viewer) = &state.station.viewer {
        for (name, kind, help, value) in [
            (
                "trident_rerun_cycles_logged_total",
                "counter",
                "Control cycles handed to the rerun SDK.",
                viewer.cycles_logged.load(Ordering::Relaxed),
            ),
            (
                "trident_rerun_cycles_dropped_total",
                "counter",
                "Control cycles the rerun sink did not log (fell behind, or no viewer connected).",
                viewer.cycles_dropped.load(Ordering::Relaxed),
            ),
            (
                "trident_rerun_connected",
                "gauge",
                "1 while the rerun sink's data flows (a file, or a connected viewer).",
                viewer.connected.load(Ordering::Relaxed) as u64,
            ),
        ] {
            scalar(&mut out, name, kind, help, value);
        }
    }
    if let Some(fox) = &state.station.foxglove {
        for (name, kind, help, value) in [
            (
                "trident_foxglove_cycles_sent_total",
                "counter",
                "Control cycles sent to the Foxglove server's clients (/trident/state and /trident/scene).",
                fox.cycles_sent.load(Ordering::Relaxed),
            ),
            (
                "trident_foxglove_cycles_dropped_total",
                "counter",
                "Control cycles the Foxglove feed did not read before the sample ring overwrote them.",
                fox.cycles_dropped.load(Ordering::Relaxed),
            ),
            (
                "trident_foxglove_cycles_unsubscribed_total",
                "counter",
                "Control cycles read while no Foxglove client subscribed (not encoded).",
                fox.cycles_unsubscribed.load(Ordering::Relaxed),
            ),
            (
                "trident_foxglove_events_sent_total",
                "counter",
                "Events sent on /trident/events.",
                fox.events_sent.load(Ordering::Relaxed),
            ),
            (
                "trident_foxglove_clients",
                "gauge",
                "Foxglove clients connected.",
                fox.clients.load(Ordering::Relaxed),
            ),
            (
                "trident_foxglove_connections_total",
                "counter",
                "Foxglove clients that connected.",
                fox.connections.load(Ordering::Relaxed),
            ),
            (
                "trident_foxglove_client_backlog_messages",
                "gauge",
                "Each Foxglove client's queue; a client further behind loses its oldest messages.",
                fox.backlog_messages.load(Ordering::Relaxed),
            ),
        ] {
            scalar(&mut out, name, kind, help, value);
        }
    }
    if let Some(fleet) = &state.station.fleet {
        let c = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
        for (name, kind, help, value) in [
            (
                "trident_fleet_connected",
                "gauge",
                "1 while the fleet bus (a router or a peer) is reached.",
                c(&fleet.connected),
            ),
            (
                "trident_fleet_disconnections_total",
                "counter",
                "Times the fleet bus was lost after it had been reached.",
                c(&fleet.disconnections),
            ),
            (
                "trident_fleet_cycles_published_total",
                "counter",
                "Control cycles published on trident/<robot>/cycles.",
                c(&fleet.cycles_published),
            ),
            (
                "trident_fleet_batches_published_total",
                "counter",
                "Cycle batches published (one message each).",
                c(&fleet.batches_published),
            ),
            (
                "trident_fleet_cycles_dropped_total",
                "counter",
                "Control cycles not published: the bus was not reachable, or the session refused them.",
                c(&fleet.cycles_dropped),
            ),
            (
                "trident_fleet_cycles_lost_in_ring_total",
                "counter",
                "Control cycles the fleet thread did not read before the sample ring overwrote them.",
                c(&fleet.cycles_lost_in_ring),
            ),
            (
                "trident_fleet_status_published_total",
                "counter",
                "Status messages published.",
                c(&fleet.status_published),
            ),
            (
                "trident_fleet_events_published_total",
                "counter",
                "Events published.",
                c(&fleet.events_published),
            ),
            (
                "trident_fleet_messages_dropped_total",
                "counter",
                "Status messages and events not published (no bus, or refused).",
                c(&fleet.messages_dropped),
            ),
            (
                "trident_fleet_queries_answered_total",
                "counter",
                "info and runs queries answered.",
                c(&fleet.queries_answered),
            ),
            (
                "trident_fleet_commands_accepted_total",
                "counter",
                "Bus stop and e-stop commands the loop took.",
                c(&fleet.commands_accepted),
            ),
            (
                "trident_fleet_commands_refused_total",
                "counter",
                "Bus commands refused (token, body, busy, the loop not answering).",
                c(&fleet.commands_refused),
            ),
        ] {
            scalar(&mut out, name, kind, help, value);
        }
        let name = "trident_fleet_thread_cpu_seconds_total";
        let _ = writeln!(out, "# HELP {name} CPU time of the fleet thread.");
        let _ = writeln!(out, "# TYPE {name} counter");
        let _ = writeln!(out, "{name} {}", c(&fleet.thread_cpu_ns) as f64 * 1e-9);
    }
    let _ = writeln!(
        out,
        "# HELP trident_http_requests_total HTTP requests by route and status."
    );
    let _ = writeln!(out, "# TYPE trident_http_requests_total counter");
    let mut requests: Vec<_> = state
        .counters
        .requests
        .lock()
        .map(|r| r.iter().map(|(k, v)| (k.clone(), *v)).collect())
        .unwrap_or_default();
    requests.sort();
    for ((route, status), n) in requests {
        let _ = writeln!(
            out,
            "trident_http_requests_total{{route=\"{route}\",status=\"{status}\"}} {n}"
        );
    }
    out
}
