//! The frequency response on the live robot: `POST /api/frf`, a station job that moves it.
//! The request is checked on the model the controllers use now (its prediction against the
//! limits, the path and its approach planned from where the robot holds) before anything
//! moves; the job runs the injection like any other motion (stop and e-stop end it at once;
//! the supervisor's limits stay in force), records every cycle from the ring, and estimates.

use trident_control::frequency::{InjectionInput, Measurement, VelocityModel};
use trident_control::trajectory::PathLimits;
use trident_control::{PlantConfig, Trajectory};
use trident_runtime::RuntimeHandle;

use super::{Context, FrfReport, FrfRequest, Prepared};
use crate::station::jobs::{JobContext, JobError};

/// The loop's delay and velocity as the model should take them: the simulated plant's
/// actuation delay and encoders; for a real drive no delay beyond the zero-order hold and the
/// estimator's velocity (its rates, or filtered differences).
pub fn loop_of(handle: &RuntimeHandle, plant: Option<&PlantConfig>) -> (usize, VelocityModel) {
    let velocity = VelocityModel::of_drive(
        handle.drive_info().rate_feedback,
        &handle.estimator_config(),
    );
    let delay = plant.map_or(0, |p| p.actuation.delay_cycles);
    (delay, velocity)
}

/// Check `request` on the live robot: the prediction against its limits, then the path and
/// its approach planned from where it holds. The error says which limit.
pub fn prepare(
    handle: &RuntimeHandle,
    request: &FrfRequest,
    plant: Option<&PlantConfig>,
) -> Result<Prepared, String> {
    let model = handle.control_model();
    let (delay, velocity) = loop_of(handle, plant);
    let limits = PathLimits::with_margins(model.margins);
    let controller = handle.controller_config();
    let prepared = super::prepare(
        request,
        &super::LoopSetup {
            model: &model,
            controller: &controller,
            period_s: handle.config().period_s,
            delay_cycles: delay,
            velocity,
            limits,
            following_error_m: handle.config().limits.following_error_m,
        },
    )?;
    handle
        .plan(Trajectory::Injection(prepared.path), true)
        .map_err(|e| e.to_string())?;
    Ok(prepared)
}

/// The job's body: run the injection, then estimate. A cancel stops the robot under control.
pub fn run(
    handle: &RuntimeHandle,
    prepared: &Prepared,
    context: Context,
    job: &JobContext,
) -> Result<FrfReport, JobError> {
    if job.cancelled() {
        return Err(JobError::new(
            "cancelled",
            "cancelled before the excitation",
        ));
    }
    let path = &prepared.path;
    let axis = path.axis.index();
    let hold = path.hold_m[axis];
    let total = path.signal.total_duration_s().max(1e-9);
    let capacity = (total / handle.config().period_s).ceil() as usize + 16;
    let mut input = Vec::with_capacity(capacity);
    let mut output = Vec::with_capacity(capacity);
    let mut cross_output = Vec::with_capacity(capacity);
    let mut path_time = Vec::with_capacity(capacity);
    let mut peak_torque_nm = [0.0f64; 3];
    let mut peak_excursion_m = [0.0f64; 2];
    let mut saturated_cycles = 0;
    let limit = handle.torque_limit_nm();
    let mut last_report = -1.0;
    job.step(1, 1, "approaching the hold point");
    let approach_s = crate::job_motion::follow(
        handle,
        Trajectory::Injection(*path),
        job,
        "the excitation",
        |s| {
            input.push(s.reference_m[axis] - hold);
            output.push(s.position_m[axis] - hold);
            cross_output.push(s.position_m[1 - axis] - path.hold_m[1 - axis]);
            path_time.push(s.trajectory_time_s);
            for k in 0..3 {
                peak_torque_nm[k] = peak_torque_nm[k].max(s.torque_nm[k].abs());
            }
            for k in 0..2 {
                peak_excursion_m[k] =
                    peak_excursion_m[k].max((s.position_m[k] - path.hold_m[k]).abs());
            }
            if s.torque_nm.iter().any(|t| t.abs() >= limit) {
                saturated_cycles += 1;
            }
            let t = s.trajectory_time_s;
            if t - last_report >= 0.2 {
                last_report = t;
                job.progress(
                    0.95 * (t / total).min(1.0),
                    format!("exciting: {t:.1} of {total:.1} s"),
                );
            }
        },
    )?;
    let period_s = handle.config().period_s;
    // A stall of the host skips deadlines: the cycles the path's time jumped over are filled
    // in, so that the record is uniform as the estimate assumes.
    let skipped = fill_skipped(
        &mut path_time,
        [&mut input, &mut output, &mut cross_output],
        period_s,
    );
    if path.input == InjectionInput::Force {
        // The force is not in the sample: the path's own signal at the cycle's path time
        // (the time the loop sampled it at).
        for (u, t) in input.iter_mut().zip(&path_time) {
            *u = path.signal.value(t - approach_s);
        }
    }
    job.progress(0.95, "estimating");
    let measurement = Measurement {
        input,
        output,
        cross_output,
        period_s,
        peak_torque_nm,
        peak_excursion_m,
        saturated_cycles,
    };
    let mut report =
        super::report(prepared, &measurement, context).map_err(|e| JobError::new("estimate", e))?;
    if skipped > 0 {
        report.notes.push(format!(
            "{skipped} cycles were skipped (deadlines the host missed) and are filled in by linear interpolation"
        ));
    }
    Ok(report)
}

/// Fill in the cycles a record skipped: where `time_s` advances by k > 1 periods from one
/// cycle to the next, k − 1 cycles are inserted, `time_s` and every series interpolated
/// linearly. Returns how many were inserted.
pub fn fill_skipped(time_s: &mut Vec<f64>, series: [&mut Vec<f64>; 3], period_s: f64) -> usize {
    let steps: Vec<usize> = time_s
        .windows(2)
        .map(|w| ((w[1] - w[0]) / period_s).round().max(1.0) as usize)
        .collect();
    let inserted: usize = steps.iter().map(|k| k - 1).sum();
    if inserted == 0 {
        return 0;
    }
    let fill = |v: &[f64]| {
        let mut out = Vec::with_capacity(v.len() + inserted);
        for (i, k) in steps.iter().enumerate() {
            for j in 0..*k {
                let u = j as f64 / *k as f64;
                out.push(v[i] + u * (v[i + 1] - v[i]));
            }
        }
        out.extend(v.last());
        out
    };
    *time_s = fill(time_s);
    for s in series {
        *s = fill(s);
    }
    inserted
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Regression: a host stall skipped deadlines, and the cycles after it were estimated as if
    /// they had come one period later each (a phase error growing with frequency).
    #[test]
    fn skipped_cycles_are_filled_in_on_the_periods_grid() {
        let period = 0.002;
        let mut t = vec![0.0, 0.002, 0.004, 0.010, 0.012];
        let mut a = vec![0.0, 1.0, 2.0, 5.0, 6.0];
        let mut b = vec![0.0; 5];
        let mut c = vec![1.0; 5];
        let n = fill_skipped(&mut t, [&mut a, &mut b, &mut c], period);
        assert_eq!(n, 2);
        assert_eq!(t.len(), 7);
        for (k, tk) in t.iter().enumerate() {
            assert!((tk - k as f64 * period).abs() < 1e-12, "{t:?}");
        }
        assert_eq!(a, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(c, vec![1.0; 7]);
        let mut t = vec![0.0, 0.002];
        let mut a = vec![0.0, 1.0];
        let (mut b, mut c) = (a.clone(), a.clone());
        assert_eq!(fill_skipped(&mut t, [&mut a, &mut b, &mut c], period), 0);
    }
}
