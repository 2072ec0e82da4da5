//! The segment: three slave controllers on one line, the robot's plant behind their drives, the
//! fault injector, and the thread that answers frames on a raw socket.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU8, AtomicU32, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Instant;

use nalgebra::{Vector2, Vector3};
use trident_control::RobotDescription;
use trident_control::plant::{Plant, PlantConfig};

use crate::esc::Esc;
use crate::frame;
use crate::servo::{Servo, ServoConfig, State402};
use crate::socket::{self, RawSocket};

/// The drive error code when the plant cannot continue (left its workspace, non-finite).
pub const PLANT_FAILURE_CODE: u16 = 0xFF01;

/// How the segment is built.
#[derive(Debug, Clone)]
pub struct SegmentConfig {
    /// The drives in bus order (one to three).
    pub servos: Vec<ServoConfig>,
    /// The robot.
    pub robot: RobotDescription,
    /// The plant behind the drives (the same presets as the simulated robot's: its torque delay
    /// of `delay_cycles` periods acts on top of the bus's own timing).
    pub plant: PlantConfig,
    /// The master's cycle [s]: the plant's nominal step, and the time after which a master
    /// that sends no process data is taken for gone (the plant then moves on in real time).
    pub period_s: f64,
    /// How much faster the drives' clocks (the distributed clocks, SYNC0) run than the host's
    /// [ppm]: real crystals differ by 10–50 ppm, 100 at worst.
    pub clock_drift_ppm: f64,
}

impl SegmentConfig {
    /// The shipped robot's three axes in joint order, on plant preset `plant`.
    pub fn robot(plant: &str) -> anyhow::Result<Self> {
        Ok(Self {
            servos: (0..3).map(ServoConfig::robot_axis).collect(),
            robot: RobotDescription::default_robot(),
            plant: PlantConfig::load(plant)?,
            period_s: 0.002,
            clock_drift_ppm: 0.0,
        })
    }
}

/// Faults to inject, from any thread.
#[derive(Debug, Default)]
pub struct SegmentFaults {
    drop_frames: AtomicU32,
    link_down: AtomicBool,
    bad_wkc_frames: AtomicU32,
    axis_fault: [AtomicU32; 3],
    frozen: [AtomicBool; 3],
    refused: [AtomicU8; 3],
    /// 0x6061 forced, as its value + 256 (0: not forced).
    mode_shown: [AtomicU32; 3],
    /// A persistent fault: code << 32 | frames before it returns after a reset (0: none).
    persistent: [AtomicU64; 3],
}

fn state_code(state: Option<State402>) -> u8 {
    match state {
        None => 0,
        Some(State402::ReadyToSwitchOn) => 1,
        Some(State402::SwitchedOn) => 2,
        Some(State402::OperationEnabled) => 3,
        Some(_) => 4,
    }
}

fn code_state(code: u8) -> Option<State402> {
    match code {
        1 => Some(State402::ReadyToSwitchOn),
        2 => Some(State402::SwitchedOn),
        3 => Some(State402::OperationEnabled),
        4 => Some(State402::SwitchOnDisabled),
        _ => None,
    }
}

impl SegmentFaults {
    /// The next `n` frames are lost (not answered).
    pub fn drop_frames(&self, n: u32) {
        self.drop_frames.store(n, Ordering::Release);
    }
    /// Every frame is lost while on (a pulled cable).
    pub fn set_link_down(&self, down: bool) {
        self.link_down.store(down, Ordering::Release);
    }
    /// The next `n` process-data frames come back with working counter 0 (corrupted).
    pub fn corrupt_frames(&self, n: u32) {
        self.bad_wkc_frames.store(n, Ordering::Release);
    }
    /// The drive at bus position `position` faults with error code `code` (non-zero).
    pub fn fault_axis(&self, position: usize, code: u16) {
        self.axis_fault[position].store(code.max(1) as u32, Ordering::Release);
    }
    /// The drive at `position` stops updating its inputs (a frozen encoder and statusword).
    pub fn freeze_axis(&self, position: usize, frozen: bool) {
        self.frozen[position].store(frozen, Ordering::Release);
    }
    /// The drive at `position` refuses to enter `state` (`None`: accepts every transition).
    /// Offered: ready to switch on, switched on, operation enabled.
    pub fn refuse_state(&self, position: usize, state: Option<State402>) {
        self.refused[position].store(state_code(state), Ordering::Release);
    }
    /// The drive at `position` shows mode of operation `mode` (0x6061) whatever it was set to
    /// (`None`: the mode it was set to).
    pub fn show_mode(&self, position: usize, mode: Option<i8>) {
        let code = mode.map_or(0, |m| m as i32 as u32 + 256);
        self.mode_shown[position].store(code, Ordering::Release);
    }
    /// The drive at `position` faults with `code` now, and again `frames` process-data frames
    /// after every reset, while this stays set (`None`: its cause is gone).
    pub fn persistent_fault(&self, position: usize, fault: Option<(u16, u32)>) {
        let v = fault.map_or(0, |(code, frames)| {
            (code.max(1) as u64) << 32 | frames as u64
        });
        self.persistent[position].store(v, Ordering::Release);
        if let Some((code, _)) = fault {
            self.fault_axis(position, code);
        }
    }
    /// Remove every injected fault (a drive in fault still needs a reset).
    pub fn clear(&self) {
        self.drop_frames(0);
        self.set_link_down(false);
        self.corrupt_frames(0);
        for p in 0..3 {
            self.freeze_axis(p, false);
            self.refuse_state(p, None);
            self.show_mode(p, None);
            self.persistent_fault(p, None);
        }
    }
}

/// What the segment counts.
#[derive(Debug, Default)]
pub struct SegmentStats {
    /// Frames answered.
    pub frames: AtomicU64,
    /// Process-data (LRW) frames answered.
    pub process_data_frames: AtomicU64,
    /// Frames lost on purpose.
    pub dropped: AtomicU64,
    /// Frames that were not EtherCAT or malformed.
    pub ignored: AtomicU64,
    /// Per bus position: the last controlword received.
    pub controlword: [AtomicU32; 3],
    /// Per bus position: the statusword sent.
    pub statusword: [AtomicU32; 3],
    /// Per bus position: the joint torque applied now (f64 bits) [N·m].
    pub applied_nm: [AtomicU64; 3],
    /// Per bus position: the AL state (1 INIT, 2 PRE-OP, 4 SAFE-OP, 8 OP; +0x10 error).
    pub al_state: [AtomicU32; 3],
    /// Per bus position: the settings a master wrote, as the drive holds them: max torque
    /// 0x6072, quick stop option 0x605A, fault reaction 0x605E, abort connection 0x6007.
    pub settings: [[AtomicI64; 4]; 3],
}

/// The objects [`SegmentStats::settings`] mirrors, in its order.
pub const MIRRORED_SETTINGS: [u16; 4] = [0x6072, 0x605A, 0x605E, 0x6007];

impl SegmentStats {
    /// The joint torque the drive at `position` applies now [N·m].
    pub fn applied_nm(&self, position: usize) -> f64 {
        f64::from_bits(self.applied_nm[position].load(Ordering::Acquire))
    }
}

/// The three drives and the plant.
pub struct Segment {
    /// The slave controllers in bus order.
    pub slaves: Vec<Esc>,
    plant: Plant,
    period_s: f64,
    epoch: Instant,
    last_step_ns: u64,
    previous_angles: Option<Vector3<f64>>,
    rates_rad_s: Vector3<f64>,
    held_nm: Vector3<f64>,
    plant_failed: bool,
    faults: Arc<SegmentFaults>,
    stats: Arc<SegmentStats>,
}

impl Segment {
    /// A segment at rest at the robot's home position.
    pub fn new(config: &SegmentConfig) -> anyhow::Result<Self> {
        // Fewer than three: a bus short of a drive (the master must refuse it); a joint with no
        // drive gets no torque.
        anyhow::ensure!(
            (1..=3).contains(&config.servos.len()),
            "a segment has one to three drives"
        );
        let plant_config = config.plant.clone();
        let home = Vector2::from(config.robot.home_m);
        let plant = Plant::new(&config.robot, &plant_config, config.period_s, home)?;
        let n = config.servos.len();
        let slaves = config
            .servos
            .iter()
            .enumerate()
            .map(|(i, s)| {
                Esc::new(Servo::new(s.clone()), i, n - 1 - i)
                    .with_clock_drift_ppm(config.clock_drift_ppm)
            })
            .collect();
        let mut segment = Self {
            slaves,
            plant,
            period_s: config.period_s,
            epoch: Instant::now(),
            last_step_ns: 0,
            previous_angles: None,
            rates_rad_s: Vector3::zeros(),
            held_nm: Vector3::zeros(),
            plant_failed: false,
            faults: Arc::default(),
            stats: Arc::default(),
        };
        segment.sense(0, true);
        Ok(segment)
    }

    /// The fault injector.
    pub fn faults(&self) -> Arc<SegmentFaults> {
        self.faults.clone()
    }

    /// The counters.
    pub fn stats(&self) -> Arc<SegmentStats> {
        self.stats.clone()
    }

    /// The plant (true state).
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// This segment's clock [ns].
    pub fn now_ns(&self) -> u64 {
        self.epoch.elapsed().as_nanos() as u64
    }

    /// A kernel arrival time (realtime clock) on this segment's clock, given the realtime and
    /// segment clocks read together now.
    pub fn arrival_on_segment_clock(&self, arrival_realtime_ns: u64, realtime_now_ns: u64) -> u64 {
        let age = realtime_now_ns.saturating_sub(arrival_realtime_ns);
        self.now_ns().saturating_sub(age)
    }

    /// How far the plant moves to a frame that arrived at `arrival_ns` [s]. With SYNC0 active,
    /// the drives act on its pulses, as DC-synchronous drives do: each pulse applies the newest
    /// target torque and latches the encoder, so the plant moves by the pulses (on the
    /// reference clock, the first drive's) since the last process-data frame, and a frame that
    /// comes after its pulse leaves the previous target applied one period more. Free-running,
    /// the plant moves by the time since the last process-data frame. Arrival times are the
    /// kernel's, so this thread's own scheduling does not move the plant. Between frames
    /// (`process_data` false) the plant waits, unless the master has gone quiet for three
    /// periods.
    fn step_for(&mut self, arrival_ns: u64, process_data: bool) -> Option<f64> {
        let elapsed_ns = arrival_ns.saturating_sub(self.last_step_ns);
        let period_ns = (self.period_s * 1e9) as u64;
        let reference = self.slaves.first()?;
        match (process_data, reference.sync0_pulses(arrival_ns)) {
            (true, Some(now)) => {
                let cycle = reference.sync0_period_ns().unwrap_or(period_ns);
                let before = reference.sync0_pulses(self.last_step_ns).unwrap_or(now);
                Some((now.saturating_sub(before) * cycle) as f64 * 1e-9)
            }
            (true, None) => Some(elapsed_ns as f64 * 1e-9),
            (false, _) if elapsed_ns > 3 * period_ns => Some(elapsed_ns as f64 * 1e-9),
            (false, _) => None,
        }
    }

    /// Move the plant to a frame (or a quiet tick) at `arrival_ns` under the held torques, then
    /// latch the encoders.
    fn sense(&mut self, arrival_ns: u64, process_data: bool) {
        let Some(dt_s) = self.step_for(arrival_ns, process_data) else {
            self.latch();
            return;
        };
        self.last_step_ns = arrival_ns;
        if self.plant_failed {
            return;
        }
        if dt_s > 0.0 && self.plant.step_for(&self.held_nm, dt_s.min(1.0)).is_err() {
            self.plant_failed = true;
        }
        let reading = match self.plant.read() {
            Ok(r) if !self.plant_failed => r,
            _ => {
                self.plant_failed = true;
                for s in &mut self.slaves {
                    s.servo.fault(PLANT_FAILURE_CODE);
                }
                return;
            }
        };
        let angles = reading.angles_rad;
        if let Some(previous) = self.previous_angles
            && dt_s > 0.0
        {
            let mut delta = angles - previous;
            for d in delta.iter_mut() {
                *d = (*d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                    - std::f64::consts::PI;
            }
            self.rates_rad_s = reading.rates_rad_s.unwrap_or(delta / dt_s);
        }
        self.previous_angles = Some(angles);
        self.latch();
    }

    /// Fault injection and the encoders into each drive's inputs.
    fn latch(&mut self) {
        let Some(angles) = self.previous_angles else {
            return;
        };
        for (p, s) in self.slaves.iter_mut().enumerate() {
            let joint = s.servo.config.joint;
            s.servo.frozen = self.faults.frozen[p].load(Ordering::Acquire);
            s.servo.refused_state = code_state(self.faults.refused[p].load(Ordering::Acquire));
            s.servo.persistent_fault = match self.faults.persistent[p].load(Ordering::Acquire) {
                0 => None,
                v => Some(((v >> 32) as u16, v as u32)),
            };
            s.servo.mode_shown = match self.faults.mode_shown[p].load(Ordering::Acquire) {
                0 => None,
                code => Some((code as i32 - 256) as i8),
            };
            let code = self.faults.axis_fault[p].swap(0, Ordering::AcqRel);
            if code != 0 {
                s.servo.fault(code as u16);
            }
            s.servo.latch(angles[joint], self.rates_rad_s[joint]);
            s.update_inputs();
        }
    }

    /// The drives' torques for the next interval.
    fn actuate(&mut self) {
        let mut torque = Vector3::zeros();
        for s in &mut self.slaves {
            let joint = s.servo.config.joint;
            torque[joint] += s.servo.torque_command_nm(self.rates_rad_s[joint]);
        }
        self.held_nm = torque;
        for (p, s) in self.slaves.iter().enumerate() {
            let st = &self.stats;
            st.controlword[p].store(s.servo.controlword() as u32, Ordering::Release);
            st.statusword[p].store(s.servo.statusword() as u32, Ordering::Release);
            st.applied_nm[p].store(s.servo.applied_nm.to_bits(), Ordering::Release);
            for (k, index) in MIRRORED_SETTINGS.iter().enumerate() {
                st.settings[p][k].store(s.servo.object(*index, 0), Ordering::Release);
            }
            let (state, error, _) = s.al_status();
            st.al_state[p].store(
                state as u32 | if error { 0x10 } else { 0 },
                Ordering::Release,
            );
        }
    }

    /// One frame from the master, answered in place: `Some(len)` to send back, `None` to drop.
    pub fn handle(&mut self, frame: &mut [u8], len: usize) -> Option<usize> {
        let now = self.now_ns();
        self.handle_at(frame, len, now)
    }

    /// [`handle`](Self::handle) for a frame that arrived at `arrival_ns` on this segment's clock.
    pub fn handle_at(&mut self, frame: &mut [u8], len: usize, arrival_ns: u64) -> Option<usize> {
        let now = arrival_ns.max(self.last_step_ns);
        let f = &self.faults;
        let lost = f.link_down.load(Ordering::Acquire)
            || f.drop_frames
                .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| n.checked_sub(1))
                .is_ok();
        if len >= 14 && u16::from_be_bytes([frame[12], frame[13]]) == frame::ETHERTYPE && lost {
            if frame[6] & 0x02 == 0 {
                self.stats.dropped.fetch_add(1, Ordering::Relaxed);
            }
            self.tick();
            return None;
        }
        self.sense(now, frame::carries_process_data(&frame[..len]));
        let wkc_fault = self.faults.bad_wkc_frames.load(Ordering::Acquire) > 0;
        match frame::process(&mut frame[..len], &mut self.slaves, now, wkc_fault) {
            Ok(summary) => {
                if summary.process_data {
                    self.stats
                        .process_data_frames
                        .fetch_add(1, Ordering::Relaxed);
                    if wkc_fault {
                        let _ = self.faults.bad_wkc_frames.fetch_update(
                            Ordering::AcqRel,
                            Ordering::Acquire,
                            |n| n.checked_sub(1),
                        );
                    }
                }
                for s in &mut self.slaves {
                    if s.outputs_arrived {
                        s.outputs_arrived = false;
                        let outputs = s.outputs().to_vec();
                        s.servo.outputs(&outputs);
                    }
                    s.tick(now);
                }
                self.actuate();
                self.stats.frames.fetch_add(1, Ordering::Relaxed);
                Some(len)
            }
            Err(_) => {
                self.stats.ignored.fetch_add(1, Ordering::Relaxed);
                None
            }
        }
    }

    /// Time passes without a frame: the watchdogs run and the plant moves on.
    pub fn tick(&mut self) {
        let now = self.now_ns().max(self.last_step_ns);
        self.sense(now, false);
        for s in &mut self.slaves {
            s.tick(now);
        }
        self.actuate();
    }
}

fn realtime_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// A segment answering on an interface in its own thread.
pub struct RunningSegment {
    /// The fault injector.
    pub faults: Arc<SegmentFaults>,
    /// The counters.
    pub stats: Arc<SegmentStats>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<anyhow::Result<()>>>,
}

impl RunningSegment {
    /// Answer frames on `interface` (inside the network namespace `netns`, a path such as
    /// `/run/netns/NAME`, when given) until stopped.
    pub fn spawn(
        interface: &str,
        netns: Option<PathBuf>,
        config: &SegmentConfig,
    ) -> anyhow::Result<Self> {
        let mut segment = Segment::new(config)?;
        let (faults, stats) = (segment.faults(), segment.stats());
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let name = interface.to_string();
        let interface = interface.to_string();
        let stopping = stop.clone();
        let thread = std::thread::Builder::new().name("ecat-sim".into()).spawn(
            move || -> anyhow::Result<()> {
                let opened = (|| -> std::io::Result<RawSocket> {
                    if let Some(ns) = &netns {
                        socket::enter_netns(ns)?;
                    }
                    RawSocket::open(&interface)
                })();
                let socket = match opened {
                    Ok(s) => {
                        let _ = ready_tx.send(Ok(()));
                        s
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e.to_string()));
                        return Ok(());
                    }
                };
                let mut buf = vec![0u8; 1600];
                let result = (|| -> std::io::Result<()> {
                    while !stopping.load(Ordering::Acquire) {
                        match socket.recv(&mut buf, 1) {
                            Ok(Some(n)) => {
                                let arrival = match socket.last_arrival_ns() {
                                    Some(at) => segment.arrival_on_segment_clock(at, realtime_ns()),
                                    None => segment.now_ns(),
                                };
                                if let Some(reply) = segment.handle_at(&mut buf, n, arrival) {
                                    socket.send(&buf[..reply])?;
                                }
                            }
                            Ok(None) => segment.tick(),
                            // The cable pulled (our end down): wait for it like hardware does.
                            Err(e) if e.raw_os_error() == Some(libc::ENETDOWN) => {
                                std::thread::sleep(std::time::Duration::from_millis(1));
                                segment.tick();
                            }
                            Err(e) => return Err(e),
                        }
                    }
                    Ok(())
                })();
                if let Err(e) = &result {
                    eprintln!("trident-ecat-sim: the segment stopped answering: {e}");
                }
                Ok(result?)
            },
        )?;
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => anyhow::bail!(
                "the simulated segment could not open {name:?}: {e} (raw sockets need root or CAP_NET_RAW)"
            ),
            Err(_) => anyhow::bail!("the simulated segment's thread ended"),
        }
        Ok(Self {
            faults,
            stats,
            stop,
            thread: Some(thread),
        })
    }

    /// Stop answering.
    pub fn stop(mut self) -> anyhow::Result<()> {
        self.stop.store(true, Ordering::Release);
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(result)) => result,
            Some(Err(_)) => anyhow::bail!("the simulated segment panicked"),
            None => Ok(()),
        }
    }
}

impl Drop for RunningSegment {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
