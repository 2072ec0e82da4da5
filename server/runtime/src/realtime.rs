//! Asking the OS for real-time treatment of the loop thread, and saying what it granted.

use serde::Serialize;

use super::config::{LoopCpu, RealtimeConfig};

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
    /// The process's other threads kept off the loop's CPU.
    pub exclusive_cpu: Grant,
    /// Locked memory.
    pub memory_lock: Grant,
    /// The loop thread's stack touched before its first cycle.
    pub prefault: Grant,
    /// The hybrid wait (sleep, then spin to the deadline).
    pub spin: Grant,
    /// The PM QoS CPU latency request.
    pub cpu_dma_latency: Grant,
    /// Timer slack of 1 ns (always asked for: Linux otherwise lets a normal thread's sleeps end
    /// up to 50 µs late to batch wake-ups).
    pub timer_slack: Grant,
}

impl RealtimeReport {
    /// A report where every request has `grant` (e.g. the loop thread ended early).
    pub fn all(grant: Grant) -> Self {
        Self {
            fifo: grant.clone(),
            cpu: grant.clone(),
            exclusive_cpu: grant.clone(),
            memory_lock: grant.clone(),
            prefault: grant.clone(),
            spin: grant.clone(),
            cpu_dma_latency: grant.clone(),
            timer_slack: grant,
        }
    }
}

impl std::fmt::Display for RealtimeReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "SCHED_FIFO {}, CPU pinning {}, other threads off its CPU {}, memory lock {}, \
             prefault {}, hybrid wait {}, CPU latency request {}, timer slack {}",
            self.fifo,
            self.cpu,
            self.exclusive_cpu,
            self.memory_lock,
            self.prefault,
            self.spin,
            self.cpu_dma_latency,
            self.timer_slack
        )
    }
}

/// What must stay alive while the loop runs (the PM QoS request lasts while its file is open).
#[derive(Debug, Default)]
pub struct RealtimeGuard {
    _cpu_dma_latency: Option<std::fs::File>,
}

/// The CPUs the calling thread may run on.
fn allowed_cpus() -> Vec<usize> {
    use nix::sched::{CpuSet, sched_getaffinity};
    use nix::unistd::Pid;
    match sched_getaffinity(Pid::from_raw(0)) {
        Ok(set) => (0..CpuSet::count())
            .filter(|&c| set.is_set(c).unwrap_or(false))
            .collect(),
        Err(_) => Vec::new(),
    }
}

/// Resolve `config.cpu` (`auto` becomes the highest-numbered CPU the process may use when it
/// may use two or more, or `none`) and, when the loop has a CPU and
/// [`RealtimeConfig::exclusive_cpu`] is on, move every thread of the process that exists now
/// off it; threads started later inherit that from their parent. Call it first thing, from
/// the main thread, before the threads that should stay off the loop's CPU start; the loop
/// thread (and the drive's I/O thread) then pin themselves to it. Returns what was done for
/// [`RealtimeReport::exclusive_cpu`].
pub fn partition(config: &mut RealtimeConfig) -> Grant {
    let grant = partition_threads(config);
    // Kept for the loop thread's report: the partition is the process's, done once.
    let _ = PARTITION.set(grant.clone());
    grant
}

static PARTITION: std::sync::OnceLock<Grant> = std::sync::OnceLock::new();

fn partition_threads(config: &mut RealtimeConfig) -> Grant {
    let allowed = allowed_cpus();
    let loop_cpu = resolve_loop_cpu(config.cpu, &allowed);
    config.cpu = loop_cpu.map_or(LoopCpu::Unpinned, LoopCpu::Cpu);
    let Some(cpu) = loop_cpu else {
        return Grant::NotRequested;
    };
    if !config.exclusive_cpu {
        return Grant::NotRequested;
    }
    let others: Vec<usize> = allowed.iter().copied().filter(|&c| c != cpu).collect();
    if others.is_empty() || others.len() == allowed.len() {
        return Grant::Refused(format!(
            "the process may use CPUs {allowed:?}: none left for the other threads, or CPU \
             {cpu} is not among them"
        ));
    }
    match move_threads_to(&others) {
        Ok(n) => Grant::Granted(format!("{n} threads on CPUs {others:?}, the loop on {cpu}")),
        Err(e) => Grant::Refused(e),
    }
}

/// The loop's CPU for `choice` in a process that may use `allowed`: `auto` takes the last of
/// two or more, none of one.
pub fn resolve_loop_cpu(choice: LoopCpu, allowed: &[usize]) -> Option<usize> {
    match choice {
        LoopCpu::Auto if allowed.len() >= 2 => allowed.last().copied(),
        LoopCpu::Auto | LoopCpu::Unpinned => None,
        LoopCpu::Cpu(c) => Some(c),
    }
}

/// Set the affinity of every thread of this process to `cpus`; how many there were.
fn move_threads_to(cpus: &[usize]) -> Result<usize, String> {
    use nix::sched::{CpuSet, sched_setaffinity};
    use nix::unistd::Pid;
    let mut set = CpuSet::new();
    for &c in cpus {
        set.set(c).map_err(|e| format!("CPU {c}: {e}"))?;
    }
    let tasks =
        std::fs::read_dir("/proc/self/task").map_err(|e| format!("/proc/self/task: {e}"))?;
    let mut moved = 0;
    for task in tasks.flatten() {
        let Some(tid) = task.file_name().to_str().and_then(|t| t.parse().ok()) else {
            continue;
        };
        match sched_setaffinity(Pid::from_raw(tid), &set) {
            Ok(()) => moved += 1,
            // A thread that ended meanwhile.
            Err(nix::errno::Errno::ESRCH) => {}
            Err(e) => return Err(format!("thread {tid}: {e}")),
        }
    }
    Ok(moved)
}

/// Apply `config` (resolved by [`partition`]) to the calling thread — the loop thread, before
/// its first cycle; keep the guard until the loop ends.
pub fn apply(config: &RealtimeConfig) -> (RealtimeReport, RealtimeGuard) {
    let (cpu_dma_latency, file) = match config.cpu_dma_latency_us {
        None => (Grant::NotRequested, None),
        Some(us) => request_cpu_latency(us),
    };
    let cpu = match config.cpu.index() {
        None => Grant::NotRequested,
        Some(cpu) => pin(cpu),
    };
    // Touched first, so that the lock below takes these pages already written.
    let prefault = prefault_stack(config.prefault_stack_kib);
    let memory_lock = if config.lock_memory {
        lock_memory()
    } else {
        Grant::NotRequested
    };
    // Last: locking populates every mapped page (tens of milliseconds of kernel work), which
    // at SCHED_FIFO would hold a CPU from the other real-time threads — another loop in the
    // same process (tests run several) could not preempt it.
    let fifo = match config.fifo() {
        None => Grant::NotRequested,
        Some(priority) => set_fifo(priority),
    };
    let spin = match spin_margin_ns(config) {
        Some(ns) => Grant::Granted(format!("spins the last {} µs", ns / 1000)),
        None if config.spin_margin_us == 0 => Grant::NotRequested,
        None => Grant::Refused("the loop has no CPU of its own: sleeps all the way".into()),
    };
    let report = RealtimeReport {
        fifo,
        cpu,
        exclusive_cpu: PARTITION.get().cloned().unwrap_or(Grant::NotRequested),
        memory_lock,
        prefault,
        spin,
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

/// The hybrid wait's margin [ns] where `config` (resolved) allows it: a margin is asked for
/// and the loop has a CPU of its own, so spinning takes time from no other thread.
pub fn spin_margin_ns(config: &RealtimeConfig) -> Option<u64> {
    // The partition, not this thread's affinity: the loop thread is pinned to one CPU by now.
    spin_margin_given(config, PARTITION.get().is_some_and(Grant::is_granted))
}

fn spin_margin_given(config: &RealtimeConfig, partitioned: bool) -> Option<u64> {
    let own_cpu = config.cpu.index().is_some() && config.exclusive_cpu && partitioned;
    (config.spin_margin_us > 0 && own_cpu).then_some(config.spin_margin_us as u64 * 1000)
}

/// Apply the loop's scheduling to a thread on its path that is not the loop — the drive's
/// I/O thread (EtherCAT's TX/RX): the same SCHED_FIFO priority and CPU (the loop waits on it,
/// so it must not wait behind others); one line of what was granted.
pub fn apply_to_io_thread(config: &RealtimeConfig) -> String {
    let fifo = match config.fifo() {
        None => Grant::NotRequested,
        Some(priority) => set_fifo(priority),
    };
    let cpu = match config.cpu.index() {
        None => Grant::NotRequested,
        Some(cpu) => pin(cpu),
    };
    let _ = nix::sys::prctl::set_timerslack(1);
    format!("SCHED_FIFO {fifo}, CPU pinning {cpu}")
}

/// Write `kib` KiB of the calling thread's stack, so those pages are present before the first
/// cycle needs them.
fn prefault_stack(kib: u32) -> Grant {
    const CHUNK: usize = 4096;
    #[inline(never)]
    fn touch(chunks: usize) {
        let mut page = [0u8; CHUNK];
        std::hint::black_box(&mut page);
        if chunks > 1 {
            touch(chunks - 1);
        }
        std::hint::black_box(&page);
    }
    if kib == 0 {
        return Grant::NotRequested;
    }
    touch((kib as usize * 1024).div_ceil(CHUNK));
    Grant::Granted(format!("{kib} KiB of stack"))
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

/// Put the calling thread back under the normal scheduler (SCHED_OTHER, default nice): what a
/// dying loop thread does before its panic is reported, so that formatting the report (a
/// backtrace takes a while) never holds a real-time CPU that another loop may share.
pub fn leave_realtime() {
    set_normal(thread_priority::NormalThreadSchedulePolicy::Other);
}

/// Put the calling thread under SCHED_IDLE (else the lowest normal priority): it, and the
/// threads it starts (which inherit the policy), get only the CPU that the control loop and the
/// rest of the process do not want. For background computation: snapshots, tuning.
pub fn lower_to_idle() {
    if !set_normal(thread_priority::NormalThreadSchedulePolicy::Idle) {
        let _ = thread_priority::set_current_thread_priority(thread_priority::ThreadPriority::Min);
    }
}

/// The calling thread under the normal-class `policy` at its lowest priority; whether the OS
/// granted it.
fn set_normal(policy: thread_priority::NormalThreadSchedulePolicy) -> bool {
    use thread_priority::{
        ThreadPriority, ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
    };
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Min,
        ThreadSchedulePolicy::Normal(policy),
    )
    .is_ok()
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

/// Lock the pages mapped now: the loop's code, its heap (allocated before it starts, never
/// after) and stacks. Not future ones (`MCL_FUTURE`): every later allocation of the server's
/// other threads would then be populated and count against the lock limit, where going over
/// it makes an allocation fail.
fn lock_memory() -> Grant {
    use nix::sys::mman::{MlockAllFlags, mlockall};
    match mlockall(MlockAllFlags::MCL_CURRENT) {
        Ok(()) => Grant::Granted("the pages mapped at start".into()),
        Err(e) => Grant::Refused(format!("{e}; needs CAP_IPC_LOCK or ulimit -l")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Nothing asked for: no pinning, no lock, no prefault (the test runner's memory is not
    /// locked).
    fn nothing() -> RealtimeConfig {
        RealtimeConfig {
            fifo_priority: None,
            cpu: LoopCpu::Unpinned,
            lock_memory: false,
            prefault_stack_kib: 0,
            spin_margin_us: 0,
            ..RealtimeConfig::default()
        }
    }

    #[test]
    fn nothing_requested_means_nothing_tried() {
        let (r, _guard) = apply(&nothing());
        assert_eq!(r.fifo, Grant::NotRequested);
        assert_eq!(r.cpu, Grant::NotRequested);
        assert_eq!(r.memory_lock, Grant::NotRequested);
        assert_eq!(r.prefault, Grant::NotRequested);
        assert_eq!(r.spin, Grant::NotRequested);
    }

    /// Whatever the OS answers, a request comes back granted or refused with a reason, never a
    /// panic (run in a thread of its own so the test runner's threads keep their scheduling).
    #[test]
    fn requests_are_granted_or_refused_cleanly() {
        let r = std::thread::spawn(|| {
            apply(&RealtimeConfig {
                fifo_priority: Some(10),
                cpu: LoopCpu::Cpu(0),
                prefault_stack_kib: 64,
                ..nothing()
            })
            .0
        })
        .join()
        .unwrap();
        assert!(matches!(r.fifo, Grant::Granted(_) | Grant::Refused(_)));
        assert!(matches!(r.cpu, Grant::Granted(_) | Grant::Refused(_)));
        assert_eq!(r.prefault, Grant::Granted("64 KiB of stack".into()));
        let bad_cpu = std::thread::spawn(|| pin(100_000)).join().unwrap();
        assert!(matches!(bad_cpu, Grant::Refused(_)), "{bad_cpu:?}");
    }

    #[test]
    fn auto_takes_the_last_cpu_of_two_or_more_and_none_of_one() {
        assert_eq!(resolve_loop_cpu(LoopCpu::Auto, &[0, 1, 2, 3]), Some(3));
        assert_eq!(resolve_loop_cpu(LoopCpu::Auto, &[2, 5]), Some(5));
        assert_eq!(resolve_loop_cpu(LoopCpu::Auto, &[0]), None);
        assert_eq!(resolve_loop_cpu(LoopCpu::Unpinned, &[0, 1]), None);
        assert_eq!(resolve_loop_cpu(LoopCpu::Cpu(0), &[0, 1]), Some(0));
    }

    /// The hybrid wait spins only where the loop has a CPU of its own.
    #[test]
    fn the_hybrid_wait_needs_a_cpu_of_the_loops_own() {
        let unpinned = RealtimeConfig {
            spin_margin_us: 50,
            ..nothing()
        };
        assert_eq!(spin_margin_given(&unpinned, true), None);
        let pinned = RealtimeConfig {
            cpu: LoopCpu::Cpu(1),
            ..unpinned
        };
        assert_eq!(spin_margin_given(&pinned, true), Some(50_000));
        // Others share its CPU: the partition was refused, or not asked for.
        assert_eq!(spin_margin_given(&pinned, false), None);
        let shared = RealtimeConfig {
            exclusive_cpu: false,
            ..pinned
        };
        assert_eq!(spin_margin_given(&shared, true), None);
        let off = RealtimeConfig {
            spin_margin_us: 0,
            ..pinned
        };
        assert_eq!(spin_margin_given(&off, true), None);
    }
}
