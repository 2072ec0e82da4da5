//! [`DriveMonitor`]: what a drive publishes for operators each cycle — per axis its CiA 402
//! statusword, error code and actual torque, and for a bus its frame counters and exchange
//! times — in atomics, written by the loop thread without locks and read by anyone.

use std::sync::atomic::{AtomicU8, AtomicU32, AtomicU64, Ordering};

use serde::Serialize;

use crate::cia402::{self, Cia402State};
use crate::sample::FaultKind;
use crate::sim_drive::SIM_WATCHDOG;

/// Upper bounds of the exchange-time histogram's buckets [µs] (the last bucket is open).
pub const EXCHANGE_BUCKETS_US: [u64; 10] = [25, 50, 100, 200, 300, 500, 1000, 2000, 5000, 20000];

#[derive(Debug, Default)]
struct AxisCell {
    statusword: AtomicU32,
    error_code: AtomicU32,
    torque_actual_bits: AtomicU64,
    joint: AtomicU8,
}

/// Frame counters and exchange times of a fieldbus.
#[derive(Debug, Default)]
pub struct BusCounters {
    /// Process-data exchanges attempted.
    pub frames: AtomicU64,
    /// Exchanges that came back with the wrong working counter.
    pub working_counter_errors: AtomicU64,
    /// Exchanges that did not come back in time (lost frames).
    pub lost_frames: AtomicU64,
    /// Exchanges where a slave was not in OP.
    pub state_errors: AtomicU64,
    /// Frames that came back after their exchange had given up on them.
    pub late_frames: AtomicU64,
    /// Sum of exchange times [ns].
    pub exchange_ns_sum: AtomicU64,
    /// Longest exchange [ns].
    pub exchange_ns_max: AtomicU64,
    /// Exchanges per [`EXCHANGE_BUCKETS_US`] bucket (the last counts the rest).
    pub exchange_buckets: [AtomicU64; EXCHANGE_BUCKETS_US.len() + 1],
    /// Distributed clocks: the bus's system time minus the start of its SYNC0 cycle at the
    /// last exchange [ns] (0 without DC).
    pub dc_cycle_offset_ns: AtomicU64,
}

impl BusCounters {
    /// Count one exchange that took `ns`.
    pub fn exchanged(&self, ns: u64) {
        self.frames.fetch_add(1, Ordering::Relaxed);
        self.exchange_ns_sum.fetch_add(ns, Ordering::Relaxed);
        self.exchange_ns_max.fetch_max(ns, Ordering::Relaxed);
        let us = ns / 1000;
        let bucket = EXCHANGE_BUCKETS_US
            .iter()
            .position(|&b| us < b)
            .unwrap_or(EXCHANGE_BUCKETS_US.len());
        self.exchange_buckets[bucket].fetch_add(1, Ordering::Relaxed);
    }

    /// A copy of the counters.
    pub fn snapshot(&self) -> BusSnapshot {
        let r = |a: &AtomicU64| a.load(Ordering::Relaxed);
        BusSnapshot {
            frames: r(&self.frames),
            working_counter_errors: r(&self.working_counter_errors),
            lost_frames: r(&self.lost_frames),
            state_errors: r(&self.state_errors),
            late_frames: r(&self.late_frames),
            exchange_s_sum: r(&self.exchange_ns_sum) as f64 * 1e-9,
            exchange_s_max: r(&self.exchange_ns_max) as f64 * 1e-9,
            exchange_buckets: self.exchange_buckets.iter().map(r).collect(),
            dc_cycle_offset_s: r(&self.dc_cycle_offset_ns) as f64 * 1e-9,
        }
    }
}

/// A copy of [`BusCounters`].
#[derive(Debug, Clone, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct BusSnapshot {
    /// Process-data exchanges attempted.
    pub frames: u64,
    /// Exchanges with the wrong working counter.
    pub working_counter_errors: u64,
    /// Exchanges that did not come back in time.
    pub lost_frames: u64,
    /// Exchanges where a slave was not in OP.
    pub state_errors: u64,
    /// Frames that came back after their exchange had given up on them.
    pub late_frames: u64,
    /// Sum of exchange times [s].
    pub exchange_s_sum: f64,
    /// Longest exchange [s].
    pub exchange_s_max: f64,
    /// Exchanges per bucket of [`EXCHANGE_BUCKETS_US`] (one more: the rest).
    pub exchange_buckets: Vec<u64>,
    /// Distributed clocks: system time into the SYNC0 cycle at the last exchange [s].
    pub dc_cycle_offset_s: f64,
}

/// One axis as an operator sees it.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct AxisStatus {
    /// The drive's place on the bus (0 first).
    pub axis: u8,
    /// The active joint it turns (0, 1, 2).
    pub joint: u8,
    /// CiA 402 state from the statusword.
    pub state: Cia402State,
    /// The statusword (0x6041).
    pub statusword: u16,
    /// The error code (0x603F), 0 when none.
    pub error_code: u16,
    /// The code's standard meaning.
    pub error_text: String,
    /// Torque the drive reports at the joint [N·m].
    pub torque_actual_nm: f64,
}

/// The simulated drive's watchdog as it expired: how long the loop had written no torque, and
/// the watchdog it outlasted. A host stall, not a drive fault: the texts say so and name the
/// setting (`--sim-watchdog-periods`), where a real drive's 0x8130 sends the operator to the drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimWatchdogTrip {
    /// Plant time from the loop's last write to the read that found the watchdog expired [s].
    pub gap_s: f64,
    /// The watchdog [s].
    pub watchdog_s: f64,
    /// The watchdog [loop periods].
    pub periods: u32,
}

impl SimWatchdogTrip {
    /// The fault in words, with what to do.
    pub fn text(&self) -> String {
        format!(
            "the simulated drive's watchdog: the loop wrote no torque for {} (watchdog {} = {} \
             periods); the host stalled — raise --sim-watchdog-periods ([drive] \
             sim_watchdog_periods) or run with real-time priority",
            ms(self.gap_s),
            ms(self.watchdog_s),
            self.periods
        )
    }
}

/// A duration in milliseconds, to 0.1 ms below 10 ms.
fn ms(s: f64) -> String {
    let ms = s * 1e3;
    if ms < 10.0 {
        format!("{ms:.1} ms")
    } else {
        format!("{ms:.0} ms")
    }
}

/// [`SimWatchdogTrip`] in atomics (`gap_ns` 0: none since the last reset).
#[derive(Debug, Default)]
struct SimWatchdogCell {
    gap_ns: AtomicU64,
    watchdog_ns: AtomicU64,
    periods: AtomicU32,
}

/// What a drive publishes (see the module docs).
#[derive(Debug, Default)]
pub struct DriveMonitor {
    axes: [AxisCell; 3],
    /// Per axis, the statusword last seen while an enable was under way (`u32::MAX`: none yet),
    /// so that an enable that timed out names where it was stuck after torque went off.
    enabling_statusword: [AtomicU32; 3],
    /// The bus position + 1 of a drive whose inputs froze (0: none), until a fault reset.
    frozen_axis: AtomicU8,
    /// Unchanged exchanges (while the target moved) that make the drive call an axis frozen; 0:
    /// the drive does not watch for frozen inputs.
    frozen_cycles: u8,
    /// The bus counters; all zero for a drive without a bus.
    pub bus: BusCounters,
    has_bus: bool,
    /// The simulated drive's last watchdog expiry, until a fault reset.
    sim_watchdog: SimWatchdogCell,
}

impl DriveMonitor {
    /// A monitor for three axes on joints 0, 1, 2; `has_bus`: whether [`bus`](Self::bus) is
    /// meaningful.
    pub fn new(has_bus: bool) -> Self {
        let m = Self {
            has_bus,
            ..Self::default()
        };
        for j in 0..3 {
            m.axes[j].joint.store(j as u8, Ordering::Relaxed);
            m.enabling_statusword[j].store(u32::MAX, Ordering::Relaxed);
        }
        m
    }

    /// The same monitor, from a drive that calls an axis frozen after `cycles` unchanged
    /// exchanges while its target moved (see [`frozen_cycles`](Self::frozen_cycles)).
    pub fn with_frozen_cycles(mut self, cycles: u8) -> Self {
        self.frozen_cycles = cycles;
        self
    }

    /// How many unchanged exchanges (while the target moved) make the drive call an axis
    /// frozen, for the operator's explanation of [`frozen_axis`](Self::frozen_axis); 0: the
    /// drive does not watch for frozen inputs.
    pub fn frozen_cycles(&self) -> u8 {
        self.frozen_cycles
    }

    /// Whether the drive is on a fieldbus.
    pub fn has_bus(&self) -> bool {
        self.has_bus
    }

    /// The axis at `axis` turns `joint`.
    pub fn set_joint(&self, axis: usize, joint: usize) {
        self.axes[axis].joint.store(joint as u8, Ordering::Relaxed);
    }

    /// This cycle's state of `axis`.
    pub fn publish_axis(&self, axis: usize, statusword: u16, error_code: u16, torque_nm: f64) {
        let a = &self.axes[axis];
        a.statusword.store(statusword as u32, Ordering::Relaxed);
        a.error_code.store(error_code as u32, Ordering::Relaxed);
        a.torque_actual_bits
            .store(torque_nm.to_bits(), Ordering::Relaxed);
    }

    /// The three axes' statuswords now (atomics only: the loop records them each cycle).
    pub fn statuswords(&self) -> [u16; 3] {
        [0, 1, 2].map(|i| self.axes[i].statusword.load(Ordering::Relaxed) as u16)
    }

    /// The three axes now.
    pub fn axes(&self) -> Vec<AxisStatus> {
        self.axes
            .iter()
            .enumerate()
            .map(|(i, a)| {
                let statusword = a.statusword.load(Ordering::Relaxed) as u16;
                let error_code = a.error_code.load(Ordering::Relaxed) as u16;
                AxisStatus {
                    axis: i as u8,
                    joint: a.joint.load(Ordering::Relaxed),
                    state: Cia402State::from_statusword(statusword),
                    statusword,
                    error_code,
                    error_text: match self.sim_watchdog_trip() {
                        Some(trip) if error_code == SIM_WATCHDOG => format!(
                            "the simulated drive's watchdog: no torque for {} (the host stalled)",
                            ms(trip.gap_s)
                        ),
                        _ => cia402::error_text(error_code).to_string(),
                    },
                    torque_actual_nm: f64::from_bits(a.torque_actual_bits.load(Ordering::Relaxed)),
                }
            })
            .collect()
    }

    /// The drive at `axis` answers with inputs that stopped changing (a hung drive).
    pub fn publish_frozen(&self, axis: usize) {
        self.frozen_axis.store(axis as u8 + 1, Ordering::Relaxed);
    }

    /// A fault reset: no drive is known frozen any more.
    pub fn clear_frozen(&self) {
        self.frozen_axis.store(0, Ordering::Relaxed);
    }

    /// The axis whose inputs froze, if one did since the last fault reset.
    pub fn frozen_axis(&self) -> Option<AxisStatus> {
        let p = self.frozen_axis.load(Ordering::Relaxed).checked_sub(1)?;
        self.axes().into_iter().nth(p as usize)
    }

    /// The simulated drive's watchdog expired `gap_s` after the loop's last write (watchdog
    /// `watchdog_s`, `periods` loop periods). Atomics only: called on the loop thread.
    pub fn publish_sim_watchdog(&self, gap_s: f64, watchdog_s: f64, periods: u32) {
        let c = &self.sim_watchdog;
        c.watchdog_ns
            .store((watchdog_s * 1e9) as u64, Ordering::Relaxed);
        c.periods.store(periods, Ordering::Relaxed);
        // Last, and released: whoever sees the gap sees the rest.
        c.gap_ns
            .store(((gap_s * 1e9) as u64).max(1), Ordering::Release);
    }

    /// A fault reset: the simulated drive's watchdog expiry is forgotten.
    pub fn clear_sim_watchdog(&self) {
        self.sim_watchdog.gap_ns.store(0, Ordering::Release);
    }

    /// The simulated drive's watchdog expiry since the last fault reset, if any.
    pub fn sim_watchdog_trip(&self) -> Option<SimWatchdogTrip> {
        let c = &self.sim_watchdog;
        let gap_ns = c.gap_ns.load(Ordering::Acquire);
        (gap_ns > 0).then(|| SimWatchdogTrip {
            gap_s: gap_ns as f64 * 1e-9,
            watchdog_s: c.watchdog_ns.load(Ordering::Relaxed) as f64 * 1e-9,
            periods: c.periods.load(Ordering::Relaxed),
        })
    }

    /// The detail of a fault event in words, with what this drive knows about it: the
    /// simulated drive's watchdog says the loop stalled and by how much; anything else is
    /// [`FaultKind::describe_detail`]. Off the loop (it allocates).
    pub fn describe_fault(&self, kind: FaultKind, detail: f64) -> String {
        match self.sim_watchdog_for(kind, detail) {
            Some(trip) => format!("drive fault code {SIM_WATCHDOG:#06X}: {}", trip.text()),
            None => kind.describe_detail(detail),
        }
    }

    /// What an operator does about a fault before a reset ([`FaultKind::remedy`], except for
    /// the simulated drive's watchdog: not the drive's cause but the host's).
    pub fn fault_remedy(&self, kind: FaultKind, detail: f64) -> &'static str {
        match self.sim_watchdog_for(kind, detail) {
            Some(_) => {
                "the host stalled the loop past the simulated drive's watchdog: reset and enable; \
                 to ride out such stalls raise --sim-watchdog-periods ([drive] \
                 sim_watchdog_periods), or run serve with real-time priority (its default) on a \
                 quieter machine"
            }
            None => kind.remedy(),
        }
    }

    /// The simulated drive's watchdog expiry, when a fault event of `kind` with `detail` is it.
    fn sim_watchdog_for(&self, kind: FaultKind, detail: f64) -> Option<SimWatchdogTrip> {
        (kind == FaultKind::Drive && detail == f64::from(SIM_WATCHDOG))
            .then(|| self.sim_watchdog_trip())
            .flatten()
    }

    /// While an enable is under way: `axis` shows `statusword`.
    pub fn publish_enabling(&self, axis: usize, statusword: u16) {
        self.enabling_statusword[axis].store(statusword as u32, Ordering::Relaxed);
    }

    /// The first axis not in "operation enabled", with its state, for "enable timed out"
    /// messages: as last seen while the enable was under way where the drive says so, else now.
    pub fn first_axis_not_enabled(&self) -> Option<AxisStatus> {
        self.axes()
            .into_iter()
            .map(|mut a| {
                let seen = self.enabling_statusword[a.axis as usize].load(Ordering::Relaxed);
                if let Ok(statusword) = u16::try_from(seen) {
                    a.statusword = statusword;
                    a.state = Cia402State::from_statusword(statusword);
                }
                a
            })
            .find(|a| a.state != Cia402State::OperationEnabled)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exchanges_land_in_their_buckets() {
        let m = DriveMonitor::new(true);
        m.bus.exchanged(10_000); // 10 µs
        m.bus.exchanged(150_000); // 150 µs
        m.bus.exchanged(90_000_000); // 90 ms: the open bucket
        let s = m.bus.snapshot();
        assert_eq!(s.frames, 3);
        assert_eq!(s.exchange_buckets[0], 1);
        assert_eq!(s.exchange_buckets[3], 1);
        assert_eq!(s.exchange_buckets[EXCHANGE_BUCKETS_US.len()], 1);
        assert!((s.exchange_s_max - 0.09).abs() < 1e-12);
    }

    #[test]
    fn axes_decode_their_statuswords() {
        let m = DriveMonitor::new(false);
        m.set_joint(0, 2);
        m.publish_axis(0, 0x0237, 0, 1.5);
        m.publish_axis(1, 0x0208, 0x2310, 0.0);
        m.publish_axis(2, 0x0233, 0, 0.0);
        let axes = m.axes();
        assert_eq!(axes[0].state, Cia402State::OperationEnabled);
        assert_eq!(axes[0].joint, 2);
        assert_eq!(axes[1].state, Cia402State::Fault);
        assert_eq!(axes[1].error_text, "continuous over-current");
        assert_eq!(m.first_axis_not_enabled().unwrap().axis, 1);
    }

    #[test]
    fn the_simulated_watchdog_is_explained_as_a_host_stall_until_a_reset() {
        let m = DriveMonitor::new(false);
        let code = f64::from(SIM_WATCHDOG);
        // A real drive's 0x8130: the standard text and remedy.
        assert!(
            m.describe_fault(FaultKind::Drive, code)
                .contains("life guard")
        );
        assert_eq!(
            m.fault_remedy(FaultKind::Drive, code),
            FaultKind::Drive.remedy()
        );
        m.publish_sim_watchdog(0.0431, 0.006, 3);
        let text = m.describe_fault(FaultKind::Drive, code);
        assert_eq!(
            text,
            "drive fault code 0x8130: the simulated drive's watchdog: the loop wrote no torque \
             for 43 ms (watchdog 6.0 ms = 3 periods); the host stalled — raise \
             --sim-watchdog-periods ([drive] sim_watchdog_periods) or run with real-time \
             priority"
        );
        assert!(
            m.fault_remedy(FaultKind::Drive, code)
                .contains("--sim-watchdog-periods")
        );
        // Other faults keep their own words.
        assert_eq!(
            m.describe_fault(FaultKind::Drive, 65281.0),
            FaultKind::Drive.describe_detail(65281.0)
        );
        m.publish_axis(0, 0x0208, SIM_WATCHDOG, 0.0);
        assert!(m.axes()[0].error_text.contains("the host stalled"));
        m.clear_sim_watchdog();
        assert!(m.sim_watchdog_trip().is_none());
        assert!(
            m.describe_fault(FaultKind::Drive, code)
                .contains("life guard")
        );
    }

    #[test]
    fn a_drive_says_when_it_calls_inputs_frozen() {
        assert_eq!(DriveMonitor::new(false).frozen_cycles(), 0);
        let m = DriveMonitor::new(true).with_frozen_cycles(5);
        assert_eq!(m.frozen_cycles(), 5);
        assert!(m.frozen_axis().is_none());
        m.publish_frozen(1);
        assert_eq!(m.frozen_axis().unwrap().axis, 1);
        m.clear_frozen();
        assert!(m.frozen_axis().is_none());
    }
}
