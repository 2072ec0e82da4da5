//! [`Runtime`]: the loop on its own OS thread (`trident-rt`), with the real-time settings the
//! OS grants it.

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
        let (report_tx, report_rx) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("trident-rt".into())
            .spawn(move || {
                let (report, _guard) = realtime::apply(&config.realtime);
                let _ = report_tx.send(report);
                let mut cadence = Cadence::new(config.period_s, stats.clone())
                    .with_spin_margin_ns(realtime::spin_margin_ns(&config.realtime));
                let usage = ThreadUsage::of_this_thread();
                while !stop.load(Ordering::Relaxed) {
                    cadence.run_cycle(&mut clock, &mut control_loop);
                }
                stats
                    .thread_usage
                    .set(&ThreadUsage::of_this_thread().since(&usage));
                control_loop.drive_mut().stop();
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
