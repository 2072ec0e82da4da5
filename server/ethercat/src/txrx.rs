//! The TX/RX thread: sends the frames ethercrab marks sendable and hands back the frames that
//! return, on a raw socket. Unlike ethercrab's own task, a frame that comes back too late (after
//! its exchange timed out) is counted and dropped instead of ending the bus.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::task::{Wake, Waker};
use std::thread::JoinHandle;

use ethercrab::{PduRx, PduTx};
use trident_runtime::RealtimeConfig;

use crate::raw_socket::{RawSocket, Wakeup, wait_readable};

/// What the thread counts.
#[derive(Debug, Default)]
pub struct TxRxCounters {
    /// Frames sent.
    pub sent: AtomicU64,
    /// Frames handed back to ethercrab.
    pub received: AtomicU64,
    /// Frames that came back after their exchange had given up on them (or that no exchange
    /// was waiting for).
    pub late: AtomicU64,
    /// Failed sends (the frame is retried or times out).
    pub send_errors: AtomicU64,
    /// Exchanges their caller's own thread gave up on at its deadline (the frame timeout):
    /// every cyclic timeout, not ethercrab's timer on async-io's thread
    /// ([`crate::deadline`]).
    pub timed_out_on_caller: AtomicU64,
}

struct WakeTx(Wakeup);

impl Wake for WakeTx {
    fn wake(self: Arc<Self>) {
        self.0.wake();
    }
    fn wake_by_ref(self: &Arc<Self>) {
        self.0.wake();
    }
}

/// The running thread.
pub struct TxRx {
    thread: Option<JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    wake: Arc<WakeTx>,
    /// Its counters.
    pub counters: Arc<TxRxCounters>,
    /// What the OS granted the thread (the loop's scheduling, see
    /// [`trident_runtime::realtime::apply_to_io_thread`]), when it was asked.
    pub realtime: Option<String>,
}

impl TxRx {
    /// Open `interface` and start the thread over ethercrab's `tx` and `rx`, with the loop's
    /// scheduling `realtime` where given: the loop waits on this thread every cycle.
    pub fn spawn(
        interface: &str,
        mut tx: PduTx<'static>,
        mut rx: PduRx<'static>,
        realtime: Option<RealtimeConfig>,
    ) -> std::io::Result<Self> {
        let socket = RawSocket::open(interface)?;
        let wake = Arc::new(WakeTx(Wakeup::new()?));
        let counters = Arc::new(TxRxCounters::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (w, c, s) = (wake.clone(), counters.clone(), stop.clone());
        let (granted_tx, granted_rx) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("ecat-txrx".into())
            .spawn(move || {
                if let Some(config) = &realtime {
                    let _ = granted_tx.send(trident_runtime::realtime::apply_to_io_thread(config));
                }
                drop(granted_tx);
                let waker = Waker::from(w.clone());
                let mut buf = vec![0u8; 2048];
                use std::os::fd::AsRawFd;
                let fds = [socket.as_raw_fd(), w.0.as_raw_fd()];
                while !s.load(Ordering::Acquire) && !tx.should_exit() {
                    tx.replace_waker(&waker);
                    while let Some(frame) = tx.next_sendable_frame() {
                        let sent = frame.send_blocking(|bytes| {
                            socket
                                .send(bytes)
                                .map(|()| bytes.len())
                                .map_err(|_| ethercrab::error::Error::SendFrame)
                        });
                        match sent {
                            Ok(_) => c.sent.fetch_add(1, Ordering::Relaxed),
                            Err(_) => c.send_errors.fetch_add(1, Ordering::Relaxed),
                        };
                    }
                    match wait_readable(&fds, 10) {
                        Ok([_, woken]) => {
                            if woken {
                                w.0.clear();
                            }
                        }
                        Err(_) => break,
                    }
                    while let Ok(Some(n)) = socket.try_recv(&mut buf) {
                        match rx.receive_frame(&buf[..n]) {
                            Ok(ethercrab::ReceiveAction::Processed) => {
                                c.received.fetch_add(1, Ordering::Relaxed);
                            }
                            Ok(ethercrab::ReceiveAction::Ignored) => {}
                            Err(_) => {
                                c.late.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                }
            })?;
        Ok(Self {
            thread: Some(thread),
            stop,
            wake,
            counters,
            realtime: granted_rx.recv().ok(),
        })
    }

    /// Stop the thread and wait for it.
    pub fn stop(&mut self) {
        self.stop.store(true, Ordering::Release);
        self.wake.0.wake();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for TxRx {
    fn drop(&mut self) {
        self.stop();
    }
}
