//! A frequency-response excitation superimposed on a hold: the path of `trident frf`.
//!
//! For a [`Reference`](InjectionInput::Reference) injection the position reference of one task
//! axis is the hold plus the signal, with velocity and acceleration zero: the derivatives are
//! not fed forward, so what is measured is the feedback loop's own closed-loop response T = x/r.
//! For a [`Force`](InjectionInput::Force) injection the reference stays at the hold and the
//! signal is the task-space force [`Reference::disturbance_n`] on the axis, which every
//! controller adds to its task force before distributing it.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::{TrajectoryError, check_point};
use crate::frequency::{ExcitationSignal, InjectionInput, TaskAxis};
use crate::state::Reference;

/// An excitation on one axis around a hold point. Plain `Copy` data; sampling allocates
/// nothing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InjectionPath {
    /// The hold point [m].
    pub hold_m: Vector2<f64>,
    /// Where the signal enters.
    pub input: InjectionInput,
    /// The excited axis.
    pub axis: TaskAxis,
    /// The signal (m on the reference, N as a force).
    pub signal: ExcitationSignal,
}

impl InjectionPath {
    /// A path after checking the hold point and the signal's parameters (those that do not
    /// depend on the control period; [`ExcitationSignal::validate`] checks the band against
    /// it). Errors name the field.
    pub fn new(
        hold_m: Vector2<f64>,
        input: InjectionInput,
        axis: TaskAxis,
        signal: ExcitationSignal,
    ) -> Result<Self, TrajectoryError> {
        check_point("at", &hold_m)?;
        signal.validate_parameters().map_err(|e| match e {
            crate::frequency::FrequencyError::Invalid { field, reason } => {
                TrajectoryError::Invalid { field, reason }
            }
            other => TrajectoryError::invalid("signal", other.to_string()),
        })?;
        Ok(Self {
            hold_m,
            input,
            axis,
            signal,
        })
    }

    /// All averages [s].
    pub fn duration_s(&self) -> f64 {
        self.signal.total_duration_s()
    }

    /// The injected value at `t_s` (m or N).
    pub fn value(&self, t_s: f64) -> f64 {
        self.signal.value(t_s)
    }

    /// The reference at `t_s`: the hold, with the signal on the axis's position (velocity and
    /// acceleration zero) or as its task-space force.
    pub fn sample(&self, t_s: f64) -> Reference {
        let mut r = Reference::hold(self.hold_m);
        let v = self.signal.value(t_s);
        match self.input {
            InjectionInput::Reference => r.position_m[self.axis.index()] += v,
            InjectionInput::Force => r.disturbance_n[self.axis.index()] = v,
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frequency::SignalKind;

    fn path(input: InjectionInput, axis: TaskAxis) -> InjectionPath {
        InjectionPath::new(
            Vector2::new(0.29, 0.25),
            input,
            axis,
            ExcitationSignal::default_for(input),
        )
        .unwrap()
    }

    #[test]
    fn a_reference_injection_moves_one_axis_without_feed_forward() {
        let p = path(InjectionInput::Reference, TaskAxis::Y);
        assert_eq!(p.duration_s(), 60.0);
        assert_eq!(p.sample(0.0), Reference::hold(p.hold_m));
        for k in 1..2000 {
            let t = k as f64 * 0.0301;
            let r = p.sample(t);
            assert_eq!(r.position_m.x, 0.29);
            assert!((r.position_m.y - 0.25 - p.value(t)).abs() < 1e-15);
            assert_eq!(r.velocity_m_s, Vector2::zeros());
            assert_eq!(r.acceleration_m_s2, Vector2::zeros());
            assert_eq!(r.disturbance_n, Vector2::zeros());
        }
        assert_eq!(p.sample(61.0), Reference::hold(p.hold_m));
    }

    #[test]
    fn a_force_injection_holds_and_pushes() {
        let p = path(InjectionInput::Force, TaskAxis::X);
        let mut peak = 0.0f64;
        for k in 1..20_000 {
            let t = k as f64 * 0.003;
            let r = p.sample(t);
            assert_eq!(r.position_m, p.hold_m);
            assert_eq!(r.velocity_m_s, Vector2::zeros());
            assert_eq!(r.disturbance_n.y, 0.0);
            assert_eq!(r.disturbance_n.x, p.value(t));
            peak = peak.max(r.disturbance_n.x.abs());
        }
        assert!(peak > 0.9 * p.signal.amplitude);
    }

    #[test]
    fn bad_parameters_name_the_field() {
        let e = InjectionPath::new(
            Vector2::new(f64::NAN, 0.25),
            InjectionInput::Reference,
            TaskAxis::X,
            ExcitationSignal::default(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("`at`"), "{e}");
        let e = InjectionPath::new(
            Vector2::new(0.29, 0.25),
            InjectionInput::Reference,
            TaskAxis::X,
            ExcitationSignal {
                kind: SignalKind::Multisine,
                averages: 0,
                ..ExcitationSignal::default()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("`averages`"), "{e}");
    }
}
