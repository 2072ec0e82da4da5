//! A motion run by a job that moves the robot (the live identification, the frequency
//! response): loaded with its approach move, started, supervised like any other, and followed
//! cycle by cycle from the sample ring until the robot holds again.

use std::time::{Duration, Instant};

use trident_control::Trajectory;
use trident_runtime::sample::flags;
use trident_runtime::{Command, FaultKind, Mode, ReadOutcome, RuntimeHandle, Sample};

use crate::station::jobs::{JobContext, JobError};

/// Load `trajectory` (with its approach move), start it, and hand `each` every cycle of the
/// path itself (the approach left out, `Mode::Running`) until the robot holds again; returns
/// the approach's duration [s] (what the samples' `trajectory_time_s` counts before the path).
/// A stop, e-stop, fault or disable ends it as `cancelled`; a cancel of the job stops the robot
/// under control (which then ends it the same way); falling behind the ring or not finishing
/// in the path's time and 30 s more is `failed`.
pub fn follow(
    handle: &RuntimeHandle,
    trajectory: Trajectory,
    job: &JobContext,
    label: &str,
    mut each: impl FnMut(&Sample),
) -> Result<f64, JobError> {
    let duration = trajectory.duration_s();
    let mut reader = handle.subscribe();
    let planned = handle
        .plan(trajectory, true)
        .map_err(|e| JobError::new("failed", format!("{label}: {e}")))?;
    let approach_s = planned
        .loaded
        .approach
        .as_ref()
        .map_or(0.0, |a| a.duration_s());
    if let Err(e) = handle.load_planned(planned) {
        return Err(JobError::new("failed", format!("{label}: {e}")));
    }
    if let Err(e) = handle.command(Command::Start, trident_runtime::ANSWER_TIMEOUT) {
        return Err(JobError::new("failed", format!("{label}: {e}")));
    }
    let mut sample = Sample::default();
    let mut running = false;
    let mut stop_sent = false;
    let deadline = Instant::now() + Duration::from_secs_f64(duration + approach_s + 30.0);
    loop {
        while reader.next(&mut sample) == ReadOutcome::Record {
            match sample.mode {
                Mode::Running => {
                    running = true;
                    // The approach move is not part of the motion's data.
                    if sample.flags & flags::APPROACH == 0 {
                        each(&sample);
                    }
                }
                Mode::Enabled if running => return Ok(approach_s),
                Mode::Stopping | Mode::EStop | Mode::Fault | Mode::Disabled if running => {
                    return Err(JobError::new(
                        "cancelled",
                        format!(
                            "{label} ended in {}{}",
                            sample.mode.name(),
                            if sample.fault == FaultKind::None {
                                String::new()
                            } else {
                                format!(" ({})", sample.fault.name())
                            }
                        ),
                    ));
                }
                _ => {}
            }
        }
        // Cancelled by a request while it moves: a controlled stop, which the loop's mode
        // then reports above.
        if job.cancelled() && !stop_sent {
            stop_sent = true;
            let _ = handle.stop(trident_runtime::ANSWER_TIMEOUT);
        }
        if reader.lost() > 0 {
            return Err(JobError::new("failed", "fell behind the sample ring"));
        }
        if Instant::now() > deadline {
            return Err(JobError::new("failed", format!("{label} did not finish")));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}
