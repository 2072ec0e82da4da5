//! Asking the OS for real-time treatment of the loop thread, and saying what it granted.

use serde::Serialize;

use super::config::RealtimeConfig;

/// The outcome of one request.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(tag = "status", content = "detail", rename_all = "kebab-case")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum Grant {
    /// Not asked for.
    NotRequested,
    /// Granted, with what.
    Granted(String),
    /// Refused by the OS, with its reason; the loop runs without it.
    Refused(String),
}

impl Grant {
    /// Whether it was granted.
    pub fn is_granted(&self) -> bool {
        matches!(self, Grant::Granted(_))
    }
}

impl std::fmt::Display for Grant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Grant::NotRequested => write!(f, "not requested"),
            Grant::Granted(what) => write!(f, "granted ({what})"),
            Grant::Refused(why) => write!(f, "refused ({why})"),
        }
    }
}

/// What the loop thread got.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RealtimeReport {
    /// SCHED_FIFO priority.
    pub fifo: Grant,
    /// CPU pinning.
    pub cpu: Grant,
    /// Locked memory.
    pub memory_lock: Grant,
    /// The PM QoS CPU latency request.
    pub cpu_dma_latency: Grant,
    /// Timer slack of 1 ns (always asked for: Linux otherwise lets a normal thread's sleeps end
    /// up to 50 µs late to batch wake-ups).
    pub timer_slack: Grant,
}

impl std::fmt::Display for RealtimeReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "SCHED_FIFO {}, CPU pinning {}, memory lock {}, CPU latency request {}, timer slack {}",
            self.fifo, self.cpu, self.memory_lock, self.cpu_dma_latency, self.timer_slack
        )
    }
}

/// What must stay alive while the loop runs (the PM QoS request lasts while its file is open).
#[derive(Debug, Default)]
pub struct RealtimeGuard {
    _cpu_dma_latency: Option<std::fs::File>,
}

/// Apply `config` to the calling thread (the loop thread, before its first cycle); keep the
/// guard until the loop ends.
pub fn apply(config: &RealtimeConfig) -> (RealtimeReport, RealtimeGuard) {
    let (cpu_dma_latency, file) = match config.cpu_dma_latency_us {
        None => (Grant::NotRequested, None),
        Some(us) => request_cpu_latency(us),
    };
    let report = RealtimeReport {
        fifo: match config.fifo_priority {
            None => Grant::NotRequested,
            Some(priority) => set_fifo(priority),
        },
        cpu: match config.cpu {
            None => Grant::NotRequested,
            Some(cpu) => pin(cpu),
        },
        memory_lock: if config.lock_memory {
            lock_memory()
        } else {
            Grant::NotRequested
        },
        cpu_dma_latency,
        timer_slack: match nix::sys::prctl::set_timerslack(1) {
            Ok(()) => Grant::Granted("1 ns".into()),
            Err(e) => Grant::Refused(e.to_string()),
        },
    };
    (
        report,
        RealtimeGuard {
            _cpu_dma_latency: file,
        },
    )
}

fn request_cpu_latency(us: u32) -> (Grant, Option<std::fs::File>) {
    use std::io::Write;
    let path = "/dev/cpu_dma_latency";
    match std::fs::OpenOptions::new().write(true).open(path) {
        // The kernel takes the bound as a native-endian 32-bit integer.
        Ok(mut f) => match f.write_all(&(us as i32).to_ne_bytes()) {
            Ok(()) => (Grant::Granted(format!("{us} µs")), Some(f)),
            Err(e) => (Grant::Refused(format!("{path}: {e}")), None),
        },
        Err(e) => (Grant::Refused(format!("{path}: {e}")), None),
    }
}

fn set_fifo(priority: u8) -> Grant {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let value = match ThreadPriorityValue::try_from(priority.min(99)) {
        Ok(v) => v,
        Err(e) => return Grant::Refused(format!("priority {priority}: {e}")),
    };
    match set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    ) {
        Ok(()) => Grant::Granted(format!("priority {priority}")),
        Err(e) => Grant::Refused(format!(
            "{e:?}; needs CAP_SYS_NICE or an rtprio limit (ulimit -r)"
        )),
    }
}

fn pin(cpu: usize) -> Grant {
    use nix::sched::{CpuSet, sched_setaffinity};
    use nix::unistd::Pid;
    let mut set = CpuSet::new();
    if let Err(e) = set.set(cpu) {
        return Grant::Refused(format!("CPU {cpu}: {e}"));
    }
    match sched_setaffinity(Pid::from_raw(0), &set) {
        Ok(()) => Grant::Granted(format!("CPU {cpu}")),
        Err(e) => Grant::Refused(format!("CPU {cpu}: {e}")),
    }
}

fn lock_memory() -> Grant {
    use nix::sys::mman::{MlockAllFlags, mlockall};
    match mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
        Ok(()) => Grant::Granted("current and future pages".into()),
        Err(e) => Grant::Refused(format!("{e}; needs CAP_IPC_LOCK or ulimit -l")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_requested_means_nothing_tried() {
        let (r, _guard) = apply(&RealtimeConfig::default());
        assert_eq!(r.fifo, Grant::NotRequested);
        assert_eq!(r.cpu, Grant::NotRequested);
        assert_eq!(r.memory_lock, Grant::NotRequested);
    }

    /// Whatever the OS answers, a request comes back granted or refused with a reason, never a
    /// panic (run in a thread of its own so the test runner's threads keep their scheduling).
    #[test]
    fn requests_are_granted_or_refused_cleanly() {
        let r = std::thread::spawn(|| {
            apply(&RealtimeConfig {
                fifo_priority: Some(10),
                cpu: Some(0),
                lock_memory: false,
                cpu_dma_latency_us: None,
            })
            .0
        })
        .join()
        .unwrap();
        assert!(matches!(r.fifo, Grant::Granted(_) | Grant::Refused(_)));
        assert!(matches!(r.cpu, Grant::Granted(_) | Grant::Refused(_)));
        let bad_cpu = std::thread::spawn(|| pin(100_000)).join().unwrap();
        assert!(matches!(bad_cpu, Grant::Refused(_)), "{bad_cpu:?}");
    }
}
