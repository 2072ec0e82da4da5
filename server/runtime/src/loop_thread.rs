//! [`Runtime`]: the loop on its own OS thread (`trident-rt`), with the real-time settings the
//! OS grants it.

use std::panic::{self, AssertUnwindSafe};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use crate::RuntimeError;
use crate::cadence::Cadence;
use crate::clock::Clock;
use crate::control_loop::ControlLoop;
use crate::handle::RuntimeHandle;
use crate::realtime::{self, RealtimeReport};
use crate::timing::{StatsSnapshot, ThreadUsage};

/// The loop thread's name.
const LOOP_THREAD: &str = "trident-rt";

/// Before the process's panic hook reports a panic on the loop thread (it formats the message
/// and perhaps a backtrace, which takes a while), the thread leaves the real-time scheduler:
/// the report must not hold the loop's CPU at its priority. Installed once; the hook that was
/// there before runs after it.
fn report_loop_panics_off_the_realtime_cpu() {
    static INSTALLED: std::sync::Once = std::sync::Once::new();
    INSTALLED.call_once(|| {
        let previous = panic::take_hook();
        panic::set_hook(Box::new(move |info| {
            if std::thread::current().name() == Some(LOOP_THREAD) {
                realtime::leave_realtime();
            }
            previous(info);
        }));
    });
}

/// A panic's message, as far as it has one.
fn panic_text(payload: &(dyn std::any::Any + Send)) -> &str {
    payload
        .downcast_ref::<&str>()
        .copied()
        .or_else(|| payload.downcast_ref::<String>().map(String::as_str))
        .unwrap_or("(no message)")
}

/// The loop running on its own OS thread.
pub struct Runtime {
    handle: RuntimeHandle,
    shutdown: Arc<AtomicBool>,
    thread: Option<JoinHandle<ControlLoop>>,
    realtime: RealtimeReport,
}

impl Runtime {
    /// Start the loop thread on `clock`; returns once the thread has applied its real-time
    /// settings (see [`Runtime::realtime`]).
    pub fn spawn<C: Clock + 'static>(
        mut control_loop: ControlLoop,
        handle: RuntimeHandle,
        mut clock: C,
    ) -> Result<Self, RuntimeError> {
        let shutdown = Arc::new(AtomicBool::new(false));
        let stop = shutdown.clone();
        let config = *handle.config();
        let stats = handle.shared.stats.clone();
        let shared = handle.shared.clone();
        let (report_tx, report_rx) = std::sync::mpsc::channel();
        report_loop_panics_off_the_realtime_cpu();
        let thread = std::thread::Builder::new()
            .name(LOOP_THREAD.into())
            .spawn(move || {
                let (report, _guard) = realtime::apply(&config.realtime);
                let _ = report_tx.send(report);
                let mut cadence = Cadence::new(config.period_s, stats.clone())
                    .with_spin_margin_ns(realtime::spin_margin_ns(&config.realtime));
                let usage = ThreadUsage::of_this_thread();
                // A panic anywhere in a cycle (the controller, the drive, the supervisor) must
                // not leave the drives holding the last torque: it is caught here, torque goes
                // off below, and the failure is published for the server to report and exit.
                let ran = panic::catch_unwind(AssertUnwindSafe(|| {
                    while !stop.load(Ordering::Relaxed) {
                        cadence.run_cycle(&mut clock, &mut control_loop);
                    }
                }));
                // Torque off on every exit; a drive that panics again here is past helping, but
                // the failure is still reported.
                let stopped =
                    panic::catch_unwind(AssertUnwindSafe(|| control_loop.drive_mut().stop()));
                if let Err(payload) = ran {
                    let mut why = format!("the control loop panicked: {}", panic_text(&*payload));
                    if stopped.is_err() {
                        why.push_str("; stopping the drive panicked too");
                    }
                    let _ = shared.loop_failure.set(why);
                }
                stats
                    .thread_usage
                    .set(&ThreadUsage::of_this_thread().since(&usage));
                control_loop
            })?;
        let realtime = report_rx.recv().unwrap_or_else(|_| {
            RealtimeReport::all(realtime::Grant::Refused("loop thread ended early".into()))
        });
        Ok(Self {
            handle,
            shutdown,
            thread: Some(thread),
            realtime,
        })
    }

    /// The handle for commands and samples.
    pub fn handle(&self) -> &RuntimeHandle {
        &self.handle
    }

    /// What the OS granted the loop thread.
    pub fn realtime(&self) -> &RealtimeReport {
        &self.realtime
    }

    /// Stop the loop (the drive is disabled and stopped) and return its final statistics.
    pub fn shutdown(mut self) -> StatsSnapshot {
        self.stop_thread();
        self.handle.stats()
    }

    fn stop_thread(&mut self) {
        self.shutdown.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.handle.collect_garbage();
    }
}

impl Drop for Runtime {
    fn drop(&mut self) {
        self.stop_thread();
    }
}
