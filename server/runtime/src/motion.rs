//! The reference the loop follows: hold, a time-scaled path (with its approach move, jerk-limited
//! braking and blending into a replacement), or a jog. Everything here is `Copy` and fixed-size;
//! the trajectories themselves live in the loop's slots and are passed in by reference.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use trident_control::Reference;
use trident_control::kinematics::{Mechanism, SingularityMargins};
use trident_control::trajectory::{LinePath, Trajectory};

use super::config::{JogConfig, StopConfig};

/// Shortest braking [s]: a stop from (almost) rest still ramps over a few cycles.
const MIN_BRAKE_S: f64 = 0.005;

/// A braking ramp of the path's time rate: ṡ falls from `rate0` to 0 as 1 − (3u² − 2u³), so
/// ṡ̈ is 0 at both ends (no step in acceleration) and the jerk stays bounded.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Brake {
    tau0_s: f64,
    rate0: f64,
    elapsed_s: f64,
    duration_s: f64,
}

/// What a stop was planned to take.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BrakePlan {
    /// Time to standstill [s].
    pub duration_s: f64,
    /// Distance along the path to standstill [m].
    pub distance_m: f64,
}

/// Plan a jerk-limited stop from speed `speed_m_s`: peak deceleration 1.5·v/T and peak jerk
/// 6·v/T² of the ramp within the configured limits.
pub fn brake_plan(speed_m_s: f64, stop: &StopConfig) -> BrakePlan {
    let v = speed_m_s.abs();
    let duration_s = (1.5 * v / stop.deceleration_m_s2)
        .max((6.0 * v / stop.jerk_m_s3).sqrt())
        .max(MIN_BRAKE_S);
    BrakePlan {
        duration_s,
        distance_m: v * duration_s / 2.0,
    }
}

/// Where the loop is along one loaded trajectory, with an optional approach move before it and
/// a time rate ṡ (1 while running, falling to 0 while braking).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PathCursor {
    approach: Option<LinePath>,
    tau_s: f64,
    rate: f64,
    rate_dot: f64,
    brake: Option<Brake>,
    /// Holding at a program's M0 pause.
    paused: bool,
    /// The path time of the pause held at [s], exactly as the program has it.
    held_s: f64,
    /// The path time of the last pause resumed past [s] (−1: none yet).
    resumed_s: f64,
}

impl PathCursor {
    /// At the start of the approach (if any), running at full rate.
    pub fn new(approach: Option<LinePath>) -> Self {
        Self {
            approach,
            tau_s: 0.0,
            rate: 1.0,
            rate_dot: 0.0,
            brake: None,
            paused: false,
            held_s: -1.0,
            resumed_s: -1.0,
        }
    }

    /// Whether the cursor holds at an M0 pause.
    pub fn is_paused(&self) -> bool {
        self.paused
    }

    /// Go on past the pause held at; false when not paused.
    pub fn resume(&mut self) -> bool {
        if !self.paused {
            return false;
        }
        self.paused = false;
        // The program's own time of the pause, not τ less the approach: (a + p) − a may round
        // below p, and the pause would be found again.
        self.resumed_s = self.held_s;
        true
    }

    /// After an advance from `before_s`: stop at a program's first pause crossed on the way
    /// (the path is at rest there), unless braking.
    pub fn hold_at_pauses(&mut self, before_s: f64, trajectory: &Trajectory) {
        let Trajectory::Program(program) = trajectory else {
            return;
        };
        if self.paused || self.brake.is_some() {
            return;
        }
        let approach_s = self.approach_s();
        let from = before_s - approach_s;
        let to = self.tau_s - approach_s;
        if let Some(pause) = program.pause_within(from, to, self.resumed_s) {
            self.tau_s = approach_s + pause;
            self.held_s = pause;
            self.paused = true;
        }
    }

    fn approach_s(&self) -> f64 {
        self.approach.as_ref().map_or(0.0, |a| a.duration_s())
    }

    /// Duration of approach plus path [s].
    pub fn duration_s(&self, trajectory: &Trajectory) -> f64 {
        self.approach_s() + trajectory.duration_s()
    }

    /// Time along approach plus path [s].
    pub fn time_s(&self) -> f64 {
        self.tau_s
    }

    /// Whether the reference is still on the approach move.
    pub fn in_approach(&self) -> bool {
        self.approach.is_some() && self.tau_s < self.approach_s()
    }

    /// Whether a brake is in progress or done.
    pub fn is_braking(&self) -> bool {
        self.brake.is_some()
    }

    /// At the end of the path, or braked to rest.
    pub fn is_done(&self, trajectory: &Trajectory) -> bool {
        self.tau_s >= self.duration_s(trajectory) || (self.brake.is_some() && self.rate == 0.0)
    }

    /// Move on by `dt_s` of control time.
    pub fn advance(&mut self, dt_s: f64) {
        match &mut self.brake {
            None if self.paused => {}
            None => self.tau_s += dt_s * self.rate,
            Some(b) => {
                b.elapsed_s += dt_s;
                let u = (b.elapsed_s / b.duration_s).min(1.0);
                self.rate = b.rate0 * (1.0 - u * u * (3.0 - 2.0 * u));
                self.rate_dot = -b.rate0 * 6.0 * u * (1.0 - u) / b.duration_s;
                // ∫ṡ dt in closed form: no drift from summing.
                self.tau_s = b.tau0_s + b.rate0 * b.duration_s * (u - u * u * u + u.powi(4) / 2.0);
                if u >= 1.0 {
                    self.rate = 0.0;
                    self.rate_dot = 0.0;
                }
            }
        }
    }

    /// Start braking from the current state; returns the plan.
    pub fn brake(&mut self, trajectory: &Trajectory, stop: &StopConfig) -> BrakePlan {
        if let Some(b) = self.brake {
            // Already braking: keep the plan in progress.
            let remaining = (b.duration_s - b.elapsed_s).max(0.0);
            return BrakePlan {
                duration_s: remaining,
                distance_m: 0.0,
            };
        }
        let speed = self.sample(trajectory).velocity_m_s.norm();
        let plan = brake_plan(speed, stop);
        self.brake = Some(Brake {
            tau0_s: self.tau_s,
            // Held at a pause, the path is at rest: braking keeps it there.
            rate0: if self.paused { 0.0 } else { self.rate },
            elapsed_s: 0.0,
            duration_s: plan.duration_s,
        });
        plan
    }

    fn unscaled(&self, trajectory: &Trajectory) -> Reference {
        match &self.approach {
            Some(a) if self.tau_s < a.duration_s() => a.sample(self.tau_s),
            _ => trajectory.sample(self.tau_s - self.approach_s()),
        }
    }

    /// The reference now: the path's, time-scaled by ṡ (velocity ·ṡ, acceleration ·ṡ² + v·s̈).
    /// While braking, no force is injected: a stop ends a frequency-response injection's
    /// disturbance at once (a reference injection's offset freezes as the path's time does).
    pub fn sample(&self, trajectory: &Trajectory) -> Reference {
        let r = self.unscaled(trajectory);
        if self.rate == 1.0 && self.rate_dot == 0.0 && self.brake.is_none() {
            return r;
        }
        Reference {
            position_m: r.position_m,
            velocity_m_s: r.velocity_m_s * self.rate,
            acceleration_m_s2: r.acceleration_m_s2 * (self.rate * self.rate)
                + r.velocity_m_s * self.rate_dot,
            disturbance_n: if self.brake.is_some() {
                Vector2::zeros()
            } else {
                r.disturbance_n
            },
        }
    }
}

/// The weight of the new reference in a blend: quintic, so w, ẇ and ẅ are continuous at both
/// ends (returns w, ẇ·T, ẅ·T²).
fn quintic(u: f64) -> (f64, f64, f64) {
    let u = u.clamp(0.0, 1.0);
    let u2 = u * u;
    (
        u2 * u * (10.0 - 15.0 * u + 6.0 * u2),
        30.0 * u2 * (1.0 - u) * (1.0 - u),
        60.0 * u * (1.0 - u) * (1.0 - 2.0 * u),
    )
}

/// Blend `from` into `to` at `elapsed_s` of `duration_s`: position, velocity and acceleration
/// are continuous with `from` at the start and equal to `to` at the end.
pub fn blend(from: &Reference, to: &Reference, elapsed_s: f64, duration_s: f64) -> Reference {
    if duration_s <= 0.0 || elapsed_s >= duration_s {
        return *to;
    }
    let (w, wd, wdd) = quintic(elapsed_s / duration_s);
    let (wd, wdd) = (wd / duration_s, wdd / (duration_s * duration_s));
    let dp = to.position_m - from.position_m;
    let dv = to.velocity_m_s - from.velocity_m_s;
    Reference {
        position_m: from.position_m + dp * w,
        velocity_m_s: from.velocity_m_s + dv * w + dp * wd,
        acceleration_m_s2: from.acceleration_m_s2 * (1.0 - w)
            + to.acceleration_m_s2 * w
            + dv * (2.0 * wd)
            + dp * wdd,
        disturbance_n: from.disturbance_n * (1.0 - w) + to.disturbance_n * w,
    }
}

/// A blend from a replaced trajectory's cursor into the new one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Blend {
    /// Cursor on the replaced trajectory (kept running until the blend ends).
    pub from: PathCursor,
    /// Time since the blend began [s].
    pub elapsed_s: f64,
    /// Blend length [s].
    pub duration_s: f64,
}

/// One step of a jerk-limited velocity follower on one axis: accelerate towards `target` while
/// the velocity still to gain exceeds what ramping the acceleration down to zero would add,
/// else ramp it down; land exactly on the target once within one step. Returns (a, v).
fn follow_velocity(v: f64, a: f64, target: f64, a_max: f64, j_max: f64, dt: f64) -> (f64, f64) {
    let error = target - v;
    let step = j_max * dt;
    if error.abs() <= (a.abs() + step) * dt && a.abs() <= 2.0 * step {
        return (0.0, target);
    }
    // Velocity added while ramping a to zero at full jerk, continuous-time plus this step.
    let ramp = a * a.abs() / (2.0 * j_max) + a * dt / 2.0;
    let direction = (error - ramp).signum();
    let a_new = (a + direction * step).clamp(-a_max, a_max);
    let v_new = v + (a + a_new) * dt / 2.0;
    // Never step past the target: the follower lands on it instead.
    if (target - v_new) * error < 0.0 {
        return (0.0, target);
    }
    (a_new, v_new)
}

/// A jerk-limited task-space velocity follower for jogging.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Jog {
    position_m: Vector2<f64>,
    velocity_m_s: Vector2<f64>,
    acceleration_m_s2: Vector2<f64>,
    target_m_s: Vector2<f64>,
    last_heartbeat_s: f64,
    stopping: bool,
}

impl Jog {
    /// At rest at `position_m`, heartbeat now.
    pub fn new(position_m: Vector2<f64>, now_s: f64) -> Self {
        Self {
            position_m,
            velocity_m_s: Vector2::zeros(),
            acceleration_m_s2: Vector2::zeros(),
            target_m_s: Vector2::zeros(),
            last_heartbeat_s: now_s,
            stopping: false,
        }
    }

    /// A new target velocity, which is also a heartbeat.
    pub fn command(&mut self, target_m_s: Vector2<f64>, now_s: f64) {
        if !self.stopping {
            self.target_m_s = target_m_s;
            self.last_heartbeat_s = now_s;
        }
    }

    /// Stop for good: target zero, further commands ignored.
    pub fn stop(&mut self) {
        self.stopping = true;
        self.target_m_s = Vector2::zeros();
    }

    /// Whether a stop (asked for or from a lost heartbeat) is in progress.
    pub fn is_stopping(&self) -> bool {
        self.stopping
    }

    /// At rest with a zero target.
    pub fn is_at_rest(&self) -> bool {
        self.target_m_s == Vector2::zeros()
            && self.velocity_m_s == Vector2::zeros()
            && self.acceleration_m_s2 == Vector2::zeros()
    }

    /// One step of `dt_s`: heartbeat watchdog, a look-ahead that refuses to brake outside the
    /// margins, then the jerk-limited velocity follower.
    pub fn advance(
        &mut self,
        dt_s: f64,
        now_s: f64,
        config: &JogConfig,
        mechanism: &Mechanism,
        margins: &SingularityMargins,
    ) {
        if now_s - self.last_heartbeat_s > config.heartbeat_timeout_s {
            self.stop();
        }
        let (a_max, j_max) = (config.acceleration_m_s2, config.jerk_m_s3);
        // Where the robot would come to rest if it went on to the target velocity and then
        // braked: keep that inside the margins, with a little to spare.
        let speed = self.target_m_s.norm().max(self.velocity_m_s.norm());
        if speed > 0.0 && !self.stopping {
            let direction = if self.target_m_s.norm() > 0.0 {
                self.target_m_s / self.target_m_s.norm()
            } else {
                self.velocity_m_s / self.velocity_m_s.norm()
            };
            let stopping_distance = speed * speed / (2.0 * a_max) + speed * a_max / j_max;
            let look = self.position_m + direction * (1.25 * stopping_distance + 2e-3);
            if !mechanism.contains_with_margins(&look, margins) {
                self.target_m_s = Vector2::zeros();
            }
        }
        if dt_s <= 0.0 {
            return;
        }
        let dv = self.target_m_s - self.velocity_m_s;
        let gap = dv.norm();
        let v_old = self.velocity_m_s;
        for axis in 0..2 {
            // Each axis gets its share of the limits, so both arrive together and the vector
            // stays within them (a small floor lets an axis with no error unwind its own).
            let share = if gap > 0.0 { dv[axis].abs() / gap } else { 0.0 };
            let share = share.max(0.05);
            let (a, v) = follow_velocity(
                self.velocity_m_s[axis],
                self.acceleration_m_s2[axis],
                self.target_m_s[axis],
                a_max * share,
                j_max * share,
                dt_s,
            );
            self.velocity_m_s[axis] = v;
            self.acceleration_m_s2[axis] = a;
        }
        self.position_m += (v_old + self.velocity_m_s) * (dt_s / 2.0);
    }

    /// The reference now.
    pub fn reference(&self) -> Reference {
        Reference {
            position_m: self.position_m,
            velocity_m_s: self.velocity_m_s,
            acceleration_m_s2: self.acceleration_m_s2,
            disturbance_n: Vector2::zeros(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trident_control::RobotDescription;
    use trident_control::trajectory::CirclePath;

    #[test]
    fn regression_resume_found_the_same_pause_again_when_tau_less_the_approach_rounded_below_it() {
        use trident_control::trajectory::{MotionLimits, ProgramPath, Span};
        let at = Vector2::new(0.30, 0.25);
        let dwell = |line| Span::Dwell {
            position_m: at,
            duration_s: 0.1 + 0.2,
            source: (line, 1),
        };
        let pause = Span::Pause {
            position_m: at,
            source: (5, 1),
        };
        let program = Trajectory::Program(ProgramPath::new(at, 2, vec![dwell(4), pause, dwell(6)]));
        let Trajectory::Program(p) = &program else {
            unreachable!()
        };
        let pause_s = p.pauses_s()[0];
        // An approach whose duration makes (a + p) − a round below p.
        let approach = (1..200)
            .map(|k| {
                LinePath::new(
                    at - Vector2::new(0.0005 * k as f64, 0.0),
                    at,
                    &MotionLimits::PAPER,
                )
                .unwrap()
            })
            .find(|l| (l.duration_s() + pause_s) - l.duration_s() < pause_s)
            .expect("some approach rounds below the pause");
        let mut cursor = PathCursor::new(Some(approach));
        let dt = 0.002;
        while !cursor.is_paused() {
            let before = cursor.time_s();
            cursor.advance(dt);
            cursor.hold_at_pauses(before, &program);
            assert!(cursor.time_s() < 10.0, "never paused");
        }
        assert!(cursor.resume());
        let before = cursor.time_s();
        cursor.advance(dt);
        cursor.hold_at_pauses(before, &program);
        assert!(
            !cursor.is_paused(),
            "it paused again at the pause it was resumed from"
        );
        assert!(cursor.time_s() > before);
    }

    #[test]
    fn braking_is_smooth_and_ends_at_rest_within_plan() {
        let circle = Trajectory::Circle(CirclePath::paper());
        let stop = StopConfig::default();
        let dt = 0.0005;
        let mut c = PathCursor::new(None);
        for _ in 0..600 {
            c.advance(dt);
        }
        let start = c.sample(&circle);
        let plan = c.brake(&circle, &stop);
        // Jerk-bound here: √(6·0.5/400) = 0.0866 s > 1.5·0.5/10 = 0.075 s.
        assert!(
            (plan.duration_s - (6.0f64 * 0.5 / 400.0).sqrt()).abs() < 1e-9,
            "{plan:?}"
        );
        let mut prev = start;
        let mut travelled = 0.0;
        let mut t = 0.0;
        while !c.is_done(&circle) {
            c.advance(dt);
            t += dt;
            let r = c.sample(&circle);
            travelled += (r.position_m - prev.position_m).norm();
            // No jumps in velocity between samples: bounded by the peak acceleration.
            let dv = (r.velocity_m_s - prev.velocity_m_s).norm();
            assert!(dv <= (stop.deceleration_m_s2 + 5.0) * dt, "dv {dv}");
            prev = r;
        }
        assert!(prev.velocity_m_s.norm() == 0.0);
        assert!(t <= plan.duration_s + dt);
        assert!(
            (travelled - plan.distance_m).abs() < 1e-3,
            "{travelled} vs {plan:?}"
        );
    }

    #[test]
    fn blend_starts_on_one_reference_and_ends_on_the_other() {
        let a = Reference {
            position_m: Vector2::new(0.3, 0.2),
            velocity_m_s: Vector2::new(0.1, 0.0),
            acceleration_m_s2: Vector2::new(0.0, 1.0),
            disturbance_n: Vector2::zeros(),
        };
        let b = Reference {
            position_m: Vector2::new(0.31, 0.21),
            velocity_m_s: Vector2::new(0.0, -0.2),
            acceleration_m_s2: Vector2::zeros(),
            disturbance_n: Vector2::zeros(),
        };
        assert_eq!(blend(&a, &b, 0.0, 0.2), a);
        assert_eq!(blend(&a, &b, 0.2, 0.2), b);
        // Velocity is the derivative of position along a blend between fixed references
        // moving with their own velocities.
        let at = |t: f64| {
            let a_t = Reference {
                position_m: a.position_m + a.velocity_m_s * t,
                ..a
            };
            let b_t = Reference {
                position_m: b.position_m + b.velocity_m_s * t,
                acceleration_m_s2: Vector2::zeros(),
                ..b
            };
            let a_t = Reference {
                acceleration_m_s2: Vector2::zeros(),
                ..a_t
            };
            blend(&a_t, &b_t, t, 0.2)
        };
        let h = 1e-6;
        for k in 1..20 {
            let t = 0.01 * k as f64;
            let fd = (at(t + h).position_m - at(t - h).position_m) / (2.0 * h);
            assert!((fd - at(t).velocity_m_s).norm() < 1e-6);
            let fa = (at(t + h).velocity_m_s - at(t - h).velocity_m_s) / (2.0 * h);
            assert!((fa - at(t).acceleration_m_s2).norm() < 1e-4);
        }
    }

    /// A stop ends a force injection at once: no disturbance from the first braking sample
    /// on, while the reference itself stays continuous (a reference injection's offset freezes
    /// with the path's time).
    #[test]
    fn braking_ends_an_injection_at_once() {
        use trident_control::frequency::{ExcitationSignal, InjectionInput, TaskAxis};
        use trident_control::trajectory::InjectionPath;
        let stop = StopConfig::default();
        let dt = 0.002;
        for input in [InjectionInput::Force, InjectionInput::Reference] {
            let path = Trajectory::Injection(
                InjectionPath::new(
                    Vector2::new(0.29, 0.25),
                    input,
                    TaskAxis::X,
                    ExcitationSignal::default_for(input),
                )
                .unwrap(),
            );
            let mut c = PathCursor::new(None);
            // Into the sweep, where the signal is at full amplitude.
            let mut before = c.sample(&path);
            while c.time_s() < 3.0
                || (before.disturbance_n.x.abs() < 1.0 && input == InjectionInput::Force)
            {
                c.advance(dt);
                before = c.sample(&path);
            }
            let offset = before.position_m - Vector2::new(0.29, 0.25);
            c.brake(&path, &stop);
            let mut prev = c.sample(&path);
            assert_eq!(prev.disturbance_n, Vector2::zeros());
            assert_eq!(prev.position_m, before.position_m);
            while !c.is_done(&path) {
                c.advance(dt);
                let r = c.sample(&path);
                assert_eq!(r.disturbance_n, Vector2::zeros());
                assert_eq!(r.velocity_m_s, Vector2::zeros());
                // The offset moves on by at most the brake's few cycles of signal.
                assert!(
                    (r.position_m - prev.position_m).norm() <= 0.02 * 5e-4,
                    "{input:?}"
                );
                prev = r;
            }
            if input == InjectionInput::Reference {
                assert!(offset.x.abs() > 0.0 && offset.y == 0.0);
            }
        }
    }

    /// The shipped robot's mechanism and margins, default jog limits, a jog at rest at home.
    fn jog_at_home() -> (Mechanism, SingularityMargins, JogConfig, Jog) {
        let robot = RobotDescription::default_robot();
        let margins = SingularityMargins {
            min_sin_passive: robot.limits.min_sin_passive,
            sigma_min_u: robot.limits.min_sigma_u,
        };
        (
            robot.mechanism(),
            margins,
            JogConfig::default(),
            Jog::new(Vector2::from(robot.home_m), 0.0),
        )
    }

    #[test]
    fn jog_ramps_to_speed_and_stops_without_overshoot() {
        let (mechanism, margins, config, mut jog) = jog_at_home();
        let dt = 0.002;
        let target = Vector2::new(0.1, 0.0);
        let mut t = 0.0;
        let mut peak_a: f64 = 0.0;
        for _ in 0..200 {
            t += dt;
            jog.command(target, t);
            jog.advance(dt, t, &config, &mechanism, &margins);
            peak_a = peak_a.max(jog.reference().acceleration_m_s2.norm());
        }
        assert_eq!(jog.reference().velocity_m_s, target);
        assert!(peak_a <= config.acceleration_m_s2 + 1e-9);
        jog.stop();
        let mut max_speed: f64 = 0.0;
        for _ in 0..200 {
            t += dt;
            jog.advance(dt, t, &config, &mechanism, &margins);
            max_speed = max_speed.max(jog.reference().velocity_m_s.norm());
            assert!(jog.reference().velocity_m_s.x >= -1e-12, "reversed");
        }
        assert!(jog.is_at_rest());
        assert!(max_speed <= 0.1 + 1e-12);
    }

    #[test]
    fn jog_stops_before_the_workspace_edge() {
        let (mechanism, margins, config, mut jog) = jog_at_home();
        let dt = 0.002;
        let mut t = 0.0;
        for _ in 0..5000 {
            t += dt;
            jog.command(Vector2::new(0.25, 0.0), t);
            jog.advance(dt, t, &config, &mechanism, &margins);
            assert!(mechanism.contains_with_margins(&jog.reference().position_m, &margins));
        }
        assert!(jog.reference().velocity_m_s.norm() < 1e-9);
    }
}
