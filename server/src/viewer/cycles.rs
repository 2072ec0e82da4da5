//! Control cycles as rerun columns: a [`CycleRow`] per cycle (from the live sample, a recorded
//! run's CSV row, or an offline experiment sample) gathered into a [`CycleBatch`] that is sent
//! with the columnar API (`send_columns`), one chunk per entity per batch.
//!
//! The batch's buffers are allocated once and reused; every cycle becomes exactly one row of
//! every per-cycle entity, on the `cycle` (sequence) and `control_time` (duration) timelines.

use nalgebra::{Vector2, Vector3};
use rerun::{LineStrips2D, Points2D, RecordingStream, RecordingStreamError, Scalars, TimeColumn};
use trident_control::Mechanism;

use super::entities::{self as ent, point};
use trident_runtime::{Mode, Sample};

/// What one cycle contributes to a recording.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CycleRow {
    /// Cycle number.
    pub seq: u64,
    /// Control time [s].
    pub time_s: f64,
    /// Supervisor mode.
    pub mode: Mode,
    /// Estimated end-effector position [m].
    pub position_m: Vector2<f64>,
    /// Desired position [m].
    pub reference_m: Vector2<f64>,
    /// Desired − estimated [m].
    pub error_m: Vector2<f64>,
    /// Torques written [N·m].
    pub torque_nm: Vector3<f64>,
    /// Theorem 1's V.
    pub lyapunov: f64,
    /// Active joint angles [rad].
    pub joint_angles_rad: Vector3<f64>,
    /// Loop timing, where the source has it (live samples and recorded runs).
    pub timing: Option<LoopTiming>,
}

/// The loop's timing in one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoopTiming {
    /// Start minus deadline [s].
    pub period_error_s: f64,
    /// The previous cycle's compute time [s] (NaN where unknown, e.g. a recorded run).
    pub compute_s: f64,
}

impl From<&Sample> for CycleRow {
    fn from(s: &Sample) -> Self {
        Self {
            seq: s.seq,
            time_s: s.time_s,
            mode: s.mode,
            position_m: s.position_m,
            reference_m: s.reference_m,
            error_m: s.error_m,
            torque_nm: s.torque_nm,
            lyapunov: s.lyapunov,
            joint_angles_rad: s.joint_angles_rad,
            timing: Some(LoopTiming {
                period_error_s: s.period_error_s,
                compute_s: s.compute_s,
            }),
        }
    }
}

/// Columns for up to `capacity` cycles, reused batch after batch.
#[derive(Debug)]
pub struct CycleBatch {
    mechanism: Mechanism,
    capacity: usize,
    seq: Vec<i64>,
    time_s: Vec<f64>,
    elbows: Vec<[[f32; 2]; 3]>,
    position: Vec<[f32; 2]>,
    reference: Vec<[f32; 2]>,
    error_mm: [Vec<f64>; 2],
    torque_nm: [Vec<f64>; 3],
    lyapunov: Vec<f64>,
    mode: Vec<f64>,
    timing_seq: Vec<i64>,
    timing_time_s: Vec<f64>,
    period_error_us: Vec<f64>,
    compute_us: Vec<f64>,
    /// Interleaved values of a multi-series entity (x0, y0, x1, y1, …), reused.
    interleaved: Vec<f64>,
}

impl CycleBatch {
    /// Empty columns for at most `capacity` cycles of `mechanism` (which places the chains).
    pub fn new(mechanism: Mechanism, capacity: usize) -> Self {
        let capacity = capacity.max(1);
        let f = || Vec::<f64>::with_capacity(capacity);
        Self {
            mechanism,
            capacity,
            seq: Vec::with_capacity(capacity),
            time_s: f(),
            elbows: Vec::with_capacity(capacity),
            position: Vec::with_capacity(capacity),
            reference: Vec::with_capacity(capacity),
            error_mm: [f(), f()],
            torque_nm: [f(), f(), f()],
            lyapunov: f(),
            mode: f(),
            timing_seq: Vec::with_capacity(capacity),
            timing_time_s: f(),
            period_error_us: f(),
            compute_us: f(),
            interleaved: Vec::with_capacity(3 * capacity),
        }
    }

    /// The mechanism that places the chains.
    pub fn mechanism(&self) -> &Mechanism {
        &self.mechanism
    }

    /// Cycles held.
    pub fn len(&self) -> usize {
        self.seq.len()
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.seq.is_empty()
    }

    /// Whether it holds `capacity` cycles (send before pushing more).
    pub fn is_full(&self) -> bool {
        self.seq.len() >= self.capacity
    }

    /// Add one cycle.
    pub fn push(&mut self, row: &CycleRow) {
        self.seq.push(row.seq as i64);
        self.time_s.push(row.time_s);
        // The chains are drawn base → passive joint → end-effector; the joints come from the
        // measured angles, so a chain shows what the encoders say.
        self.elbows.push(
            self.mechanism
                .passive_joints(&row.joint_angles_rad)
                .map(point),
        );
        let end = point(row.position_m);
        self.position.push(end);
        self.reference.push(point(row.reference_m));
        for k in 0..2 {
            self.error_mm[k].push(row.error_m[k] * 1e3);
        }
        for k in 0..3 {
            self.torque_nm[k].push(row.torque_nm[k]);
        }
        self.lyapunov.push(row.lyapunov);
        self.mode.push(row.mode as u8 as f64);
        if let Some(t) = row.timing {
            self.timing_seq.push(row.seq as i64);
            self.timing_time_s.push(row.time_s);
            self.period_error_us.push(t.period_error_s * 1e6);
            self.compute_us.push(t.compute_s * 1e6);
        }
    }

    /// Forget the cycles held (keeping the buffers).
    pub fn clear(&mut self) {
        self.seq.clear();
        self.time_s.clear();
        self.elbows.clear();
        self.position.clear();
        self.reference.clear();
        for v in &mut self.error_mm {
            v.clear();
        }
        for v in &mut self.torque_nm {
            v.clear();
        }
        self.lyapunov.clear();
        self.mode.clear();
        self.timing_seq.clear();
        self.timing_time_s.clear();
        self.period_error_us.clear();
        self.compute_us.clear();
    }

    /// Send the cycles held as one chunk per entity, then clear.
    pub fn send(&mut self, rec: &RecordingStream) -> Result<(), RecordingStreamError> {
        if self.is_empty() {
            return Ok(());
        }
        let result = self.send_columns(rec);
        self.clear();
        result
    }

    fn send_columns(&mut self, rec: &RecordingStream) -> Result<(), RecordingStreamError> {
        let n = self.len();
        let index = |seq: &[i64], time_s: &[f64]| {
            [
                TimeColumn::new_sequence(ent::CYCLE_TIMELINE, seq.iter().copied()),
                TimeColumn::new_duration_secs(ent::TIME_TIMELINE, time_s.iter().copied()),
            ]
        };
        let cycles = || index(&self.seq, &self.time_s);
        let bases = self.mechanism.base_m.map(point);
        let strips = self
            .elbows
            .iter()
            .zip(&self.position)
            .flat_map(|(elbows, end)| (0..3).map(move |i| vec![bases[i], elbows[i], *end]));
        rec.send_columns(
            ent::CHAINS,
            cycles(),
            LineStrips2D::update_fields()
                .with_strips(strips)
                .columns(std::iter::repeat_n(3, n))?,
        )?;
        for (path, points) in [
            (ent::END_EFFECTOR, &self.position),
            (ent::REFERENCE, &self.reference),
        ] {
            rec.send_columns(
                path,
                cycles(),
                Points2D::update_fields()
                    .with_positions(points.iter().copied())
                    .columns_of_unit_batches()?,
            )?;
        }
        let scalars =
            |values: &[f64]| Scalars::new(values.iter().copied()).columns_of_unit_batches();
        for (path, values) in [(ent::LYAPUNOV, &self.lyapunov), (ent::MODE, &self.mode)] {
            rec.send_columns(path, cycles(), scalars(values)?)?;
        }
        // Several series per row: one entity, so the viewer draws them in one plot.
        let mut interleaved = std::mem::take(&mut self.interleaved);
        for (path, series) in [
            (ent::ERROR, &self.error_mm[..]),
            (ent::TORQUE, &self.torque_nm[..]),
        ] {
            interleaved.clear();
            for k in 0..n {
                interleaved.extend(series.iter().map(|v| v[k]));
            }
            rec.send_columns(
                path,
                cycles(),
                Scalars::new(interleaved.iter().copied())
                    .columns(std::iter::repeat_n(series.len(), n))?,
            )?;
        }
        self.interleaved = interleaved;
        if !self.timing_seq.is_empty() {
            for (path, values) in [
                (ent::PERIOD_ERROR, &self.period_error_us),
                (ent::COMPUTE, &self.compute_us),
            ] {
                if !values.iter().any(|v| v.is_finite()) {
                    continue; // not measured (a recorded run has no compute times)
                }
                rec.send_columns(
                    path,
                    index(&self.timing_seq, &self.timing_time_s),
                    scalars(values)?,
                )?;
            }
        }
        Ok(())
    }
}
