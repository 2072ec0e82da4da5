//! The bus kept alive from start-up to the loop's first cycle.
//!
//! Why: the bus reaches OP inside the drive's `start`, and the server then starts its threads,
//! loads its run index and locks its memory before the loop's first cycle: tens of
//! milliseconds without a frame, longer than a drive's sync-manager watchdog (10 ms by
//! default), which then drops the drive to SAFE-OP with an error. A thread of its own
//! (`trident-ecat-hold`) sends the last outputs (torque off: controlword 0) every period until
//! the loop's first `read` or `write` takes the bus back — a one-time join on the loop thread,
//! at most one period long, before its cycles begin.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::bus::Bus;
use crate::pdo::{RX_BYTES, TX_BYTES};

/// The bus held by the keep-alive thread.
pub(crate) struct KeepAlive {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<(Bus, [[u8; TX_BYTES]; 3])>,
}

impl KeepAlive {
    /// Keep `bus` alive with `outputs` every `period`.
    pub(crate) fn start(
        bus: Bus,
        outputs: [[u8; RX_BYTES]; 3],
        period: Duration,
    ) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let stopping = stop.clone();
        let thread = std::thread::Builder::new()
            .name("trident-ecat-hold".into())
            .spawn(move || {
                let mut inputs = [[0u8; TX_BYTES]; 3];
                let mut next = Instant::now();
                while !stopping.load(Ordering::Acquire) {
                    // A lost frame here is the loop's to find: it checks every exchange.
                    let _ = bus.exchange(&outputs, &mut inputs);
                    next += period;
                    let now = Instant::now();
                    if next > now {
                        std::thread::sleep(next - now);
                    } else {
                        next = now;
                    }
                }
                (bus, inputs)
            })?;
        Ok(Self { stop, thread })
    }

    /// Stop and take the bus back, with the last inputs; `None` if the thread panicked.
    pub(crate) fn finish(self) -> Option<(Bus, [[u8; TX_BYTES]; 3])> {
        self.stop.store(true, Ordering::Release);
        self.thread.join().ok()
    }
}
