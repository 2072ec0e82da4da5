//! Request bodies of the API — also the manifest's record of what ran — parsed and turned into
//! the control core's types (pure: no I/O). Errors are [`RequestError`]s (the API answers them
//! 422 naming the field).

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use trident_control::controller::{ApdGains, CtGains, JointPdGains};
use trident_control::npd::{NPD_BOUNDS, NpdAxis};
use trident_control::trajectory::{
    CirclePath, CircleStart, Direction, FourierParameters, FourierPath, LinePath, MotionLimits,
    Trajectory, TrajectoryError, WaypointPath,
};
use trident_control::{ControllerGains, ControllerKind};
use utoipa::{PartialSchema, ToSchema};

/// The longest path a request may ask for [s]: validation and the preview sample the whole
/// path, so an unbounded one would be unbounded work.
pub const MAX_TRAJECTORY_DURATION_S: f64 = 600.0;

/// The most waypoints a `waypoints` path may have.
pub const MAX_WAYPOINTS: usize = 256;

/// The most samples the preview of one request computes: the path at its step
/// ([`trident_control::preview::PREVIEW_STEP_S`]) for at most [`MAX_TRAJECTORY_DURATION_S`]
/// (validation checks as many, at the runtime's check period).
pub const MAX_PREVIEW_SAMPLES: usize =
    (MAX_TRAJECTORY_DURATION_S / trident_control::preview::PREVIEW_STEP_S) as usize + 1;

/// A request's values are unacceptable: a machine-readable code, what was wrong, and the
/// field at fault where there is one.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct RequestError {
    /// E.g. `invalid_gains`, `invalid_trajectory`.
    pub code: &'static str,
    /// For a human.
    pub message: String,
    /// The request field that caused it (e.g. `gains.a1`).
    pub field: Option<String>,
}

impl RequestError {
    /// An error with this code and message.
    pub fn new(code: &'static str, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
            field: None,
        }
    }

    /// Name the field at fault.
    pub fn with_field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }
}

/// One number for every axis, or one per axis: `N` numbers (see [`Per2`], [`Per3`]). The
/// OpenAPI schema is `Per2`/`Per3`: a number, or an array of exactly `N` numbers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(
    untagged,
    bound(
        serialize = "[f64; N]: Serialize",
        deserialize = "[f64; N]: Deserialize<'de>"
    )
)]
pub enum PerAxis<const N: usize> {
    /// The same for every axis.
    All(f64),
    /// One per axis, in order.
    Each([f64; N]),
}

/// One number for both task-space axes, or one each (x, y).
pub type Per2 = PerAxis<2>;

/// One number for all three actuators, or one each (actuators 1, 2, 3).
pub type Per3 = PerAxis<3>;

impl<const N: usize> PerAxis<N> {
    fn values(self) -> [f64; N] {
        match self {
            PerAxis::All(v) => [v; N],
            PerAxis::Each(v) => v,
        }
    }
}

impl<const N: usize> PartialSchema for PerAxis<N> {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{ArrayBuilder, OneOfBuilder};
        OneOfBuilder::new()
            .description(Some(format!(
                "One number for all {N} axes, or an array of {N}, one per axis."
            )))
            .item(f64::schema())
            .item(
                ArrayBuilder::new()
                    .items(f64::schema())
                    .min_items(Some(N))
                    .max_items(Some(N)),
            )
            .into()
    }
}

impl<const N: usize> ToSchema for PerAxis<N> {
    fn name() -> std::borrow::Cow<'static, str> {
        format!("Per{N}").into()
    }
}

/// NCT gains (task space, per axis).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NctGainsBody {
    /// Proportional coefficient [1/s² in the linear zone].
    pub kp: Per2,
    /// Derivative coefficient [1/s in the linear zone].
    pub kd: Per2,
    /// Linear zone of the position error [m].
    pub d1: Per2,
    /// Linear zone of the error rate [m/s].
    pub d2: Per2,
    /// Position exponent, 0.5–1.
    pub a1: Per2,
    /// Rate exponent, 1–1.5.
    pub a2: Per2,
}

/// NPD gains (joint space, per actuator).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NpdGainsBody {
    /// [N·m/rad in the linear zone].
    pub kp: Per3,
    /// [N·m·s/rad in the linear zone].
    pub kd: Per3,
    /// [rad].
    pub d1: Per3,
    /// [rad/s].
    pub d2: Per3,
    /// 0.5–1.
    pub a1: Per3,
    /// 1–1.5.
    pub a2: Per3,
}

/// CT gains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CtGainsBody {
    /// Klp [1/s²].
    pub klp: Per2,
    /// Kld [1/s].
    pub kld: Per2,
}

/// APD gains (task-space force law).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ApdGainsBody {
    /// [N/m].
    pub kp: Per2,
    /// [N·s/m].
    pub kd: Per2,
}

/// PD gains (joint space).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PdGainsBody {
    /// [N·m/rad].
    pub kp: Per3,
    /// [N·m·s/rad].
    pub kd: Per3,
}

/// `PUT /api/controller`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(
    tag = "kind",
    content = "gains",
    rename_all = "lowercase",
    deny_unknown_fields
)]
pub enum ControllerBody {
    /// NCT.
    Nct(NctGainsBody),
    /// CT.
    Ct(CtGainsBody),
    /// APD.
    Apd(ApdGainsBody),
    /// PD.
    Pd(PdGainsBody),
    /// NPD.
    Npd(NpdGainsBody),
}

fn npd_axes<const N: usize>(
    kp: [f64; N],
    kd: [f64; N],
    d1: [f64; N],
    d2: [f64; N],
    a1: [f64; N],
    a2: [f64; N],
) -> [NpdAxis; N] {
    std::array::from_fn(|i| NpdAxis {
        kp: kp[i],
        kd: kd[i],
        d1: d1[i],
        d2: d2[i],
        a1: a1[i],
        a2: a2[i],
    })
}

impl ControllerBody {
    /// The core's gains, validated; a bad one names its field (`gains.a1`, `gains.kp[1]`).
    pub fn to_gains(self) -> Result<ControllerGains, RequestError> {
        let gains = match self {
            ControllerBody::Nct(g) => ControllerGains::Nct(npd_axes(
                g.kp.values(),
                g.kd.values(),
                g.d1.values(),
                g.d2.values(),
                g.a1.values(),
                g.a2.values(),
            )),
            ControllerBody::Npd(g) => ControllerGains::Npd(npd_axes(
                g.kp.values(),
                g.kd.values(),
                g.d1.values(),
                g.d2.values(),
                g.a1.values(),
                g.a2.values(),
            )),
            ControllerBody::Ct(g) => ControllerGains::Ct(CtGains {
                klp: g.klp.values(),
                kld: g.kld.values(),
            }),
            ControllerBody::Apd(g) => ControllerGains::Apd(ApdGains {
                kp: g.kp.values(),
                kd: g.kd.values(),
            }),
            ControllerBody::Pd(g) => ControllerGains::Pd(JointPdGains {
                kp: g.kp.values(),
                kd: g.kd.values(),
            }),
        };
        gains.validate().map_err(|e| {
            // The core names NPD axes as `a1[0]`; the API's field is the gain.
            let name = e.field.split('[').next().unwrap_or(&e.field).to_string();
            RequestError::new("invalid_gains", e.to_string()).with_field(format!("gains.{name}"))
        })?;
        Ok(gains)
    }

    /// The request form of `gains` (per-axis arrays).
    pub fn from_gains(gains: &ControllerGains) -> Self {
        fn each<const N: usize>(f: fn(&NpdAxis) -> f64, a: &[NpdAxis; N]) -> PerAxis<N> {
            PerAxis::Each(a.each_ref().map(f))
        }
        match gains {
            ControllerGains::Nct(a) => ControllerBody::Nct(NctGainsBody {
                kp: each(|x| x.kp, a),
                kd: each(|x| x.kd, a),
                d1: each(|x| x.d1, a),
                d2: each(|x| x.d2, a),
                a1: each(|x| x.a1, a),
                a2: each(|x| x.a2, a),
            }),
            ControllerGains::Npd(a) => ControllerBody::Npd(NpdGainsBody {
                kp: each(|x| x.kp, a),
                kd: each(|x| x.kd, a),
                d1: each(|x| x.d1, a),
                d2: each(|x| x.d2, a),
                a1: each(|x| x.a1, a),
                a2: each(|x| x.a2, a),
            }),
            ControllerGains::Ct(g) => ControllerBody::Ct(CtGainsBody {
                klp: Per2::Each(g.klp),
                kld: Per2::Each(g.kld),
            }),
            ControllerGains::Apd(g) => ControllerBody::Apd(ApdGainsBody {
                kp: Per2::Each(g.kp),
                kd: Per2::Each(g.kd),
            }),
            ControllerGains::Pd(g) => ControllerBody::Pd(PdGainsBody {
                kp: Per3::Each(g.kp),
                kd: Per3::Each(g.kd),
            }),
        }
    }
}

/// The allowed range of every gain of `kind`: `(name, min, max)`.
pub fn gain_bounds(kind: ControllerKind) -> Vec<(&'static str, f64, f64)> {
    use trident_control::controller::LINEAR_BOUNDS;
    let linear = |prefix: &str| {
        LINEAR_BOUNDS
            .iter()
            .filter(|(n, _, _)| n.starts_with(prefix))
            .map(|(n, lo, hi)| (n.split('.').nth(1).unwrap_or(n), *lo, *hi))
            .collect::<Vec<_>>()
    };
    match kind {
        ControllerKind::Nct | ControllerKind::Npd => NPD_BOUNDS.to_vec(),
        ControllerKind::Ct => linear("ct."),
        ControllerKind::Apd => linear("apd."),
        ControllerKind::Pd => linear("pd."),
    }
}

fn point(field: &str, p: [f64; 2]) -> Result<Vector2<f64>, RequestError> {
    if p.iter().all(|v| v.is_finite()) {
        Ok(Vector2::from(p))
    } else {
        Err(
            RequestError::new("invalid_trajectory", format!("`{field}` must be finite"))
                .with_field(field),
        )
    }
}

/// `POST /api/trajectory`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum TrajectoryBody {
    /// The paper's line.
    PaperLine {
        /// Prepend a move from the current position (default true).
        #[serde(default)]
        approach: Option<bool>,
    },
    /// The paper's circle.
    PaperCircle {
        /// Prepend a move from the current position (default true).
        #[serde(default)]
        approach: Option<bool>,
    },
    /// A straight S-curve move.
    Line {
        /// Start [m].
        from: [f64; 2],
        /// End [m].
        to: [f64; 2],
        /// [m/s].
        vmax: f64,
        /// [m/s²].
        amax: f64,
        /// [m/s³].
        jmax: f64,
        /// Prepend a move from the current position (default true).
        #[serde(default)]
        approach: Option<bool>,
    },
    /// A circle.
    Circle {
        /// Centre [m].
        center: [f64; 2],
        /// Start point [m] (sets the radius).
        start: [f64; 2],
        /// Speed [m/s].
        speed: f64,
        /// Revolutions (default 1).
        #[serde(default)]
        turns: Option<f64>,
        /// `ccw` (default) or `cw`.
        #[serde(default)]
        direction: Option<String>,
        /// Ramp-in acceleration [m/s²] (default 10).
        #[serde(default)]
        amax: Option<f64>,
        /// Ramp-in jerk [m/s³] (default 400).
        #[serde(default)]
        jmax: Option<f64>,
        /// Prepend a move from the current position (default true).
        #[serde(default)]
        approach: Option<bool>,
    },
    /// Straight segments through waypoints, stopping at each.
    Waypoints {
        /// The points [m]: 2 to 256.
        #[schema(min_items = 2, max_items = 256)]
        points: Vec<[f64; 2]>,
        /// [m/s].
        vmax: f64,
        /// [m/s²].
        amax: f64,
        /// [m/s³].
        jmax: f64,
        /// Prepend a move from the current position (default true).
        #[serde(default)]
        approach: Option<bool>,
    },
    /// A rest-to-rest Fourier series around a centre (the identification excitation): per axis
    /// x = c + Σₖ (aₖ/(ωk))(1 − cos ωkt) + (bₖ/(ωk)) sin ωkt, ω = 2π/period_s.
    Fourier {
        /// Centre [m]: where the motion starts and ends, at rest.
        centre: [f64; 2],
        /// Period of the fundamental [s].
        period_s: f64,
        /// Repetitions of the period (1 to 10000).
        periods: usize,
        /// Velocity amplitudes aₖ = [ax, ay] of harmonics k = 1..K [m/s], 1 to 8 of them, with
        /// Σ k·aₖ = 0 per axis (zero acceleration at the start).
        #[schema(min_items = 1, max_items = 8)]
        a: Vec<[f64; 2]>,
        /// Velocity amplitudes bₖ = [bx, by] [m/s], as many as `a`, with Σ bₖ = 0 per axis
        /// (zero velocity at the start).
        #[schema(min_items = 1, max_items = 8)]
        b: Vec<[f64; 2]>,
        /// Prepend a move from the current position (default true).
        #[serde(default)]
        approach: Option<bool>,
    },
    /// A motion program kept by `POST /api/programs`, by id; `{"program": id}` without a
    /// `kind` says the same.
    Program {
        /// The program's id.
        program: String,
        /// Prepend a move from the current position to its first point (default true).
        #[serde(default)]
        approach: Option<bool>,
    },
}

/// `POST /api/trajectory`'s body as read: a [`TrajectoryBody`], where `{"program": id}`
/// without a `kind` is the `program` kind.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryRequest(pub TrajectoryBody);

impl<'de> Deserialize<'de> for TrajectoryRequest {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let mut value = serde_json::Value::deserialize(d)?;
        if let Some(object) = value.as_object_mut()
            && !object.contains_key("kind")
            && object.contains_key("program")
        {
            object.insert("kind".into(), "program".into());
        }
        TrajectoryBody::deserialize(value)
            .map(Self)
            .map_err(serde::de::Error::custom)
    }
}

fn trajectory_error(e: trident_control::trajectory::TrajectoryError) -> RequestError {
    use trident_control::trajectory::TrajectoryError as E;
    let field = match &e {
        E::Invalid { field, .. } => Some(field.clone()),
        _ => None,
    };
    let error = RequestError::new("invalid_trajectory", e.to_string());
    match field {
        Some(f) => error.with_field(f),
        None => error,
    }
}

impl TrajectoryBody {
    /// Whether to prepend the approach move.
    pub fn approach(&self) -> bool {
        match self {
            TrajectoryBody::PaperLine { approach }
            | TrajectoryBody::PaperCircle { approach }
            | TrajectoryBody::Line { approach, .. }
            | TrajectoryBody::Circle { approach, .. }
            | TrajectoryBody::Waypoints { approach, .. }
            | TrajectoryBody::Fourier { approach, .. }
            | TrajectoryBody::Program { approach, .. } => approach.unwrap_or(true),
        }
    }

    /// A short name for listings.
    pub fn name(&self) -> &'static str {
        match self {
            TrajectoryBody::PaperLine { .. } => "paper-line",
            TrajectoryBody::PaperCircle { .. } => "paper-circle",
            TrajectoryBody::Line { .. } => "line",
            TrajectoryBody::Circle { .. } => "circle",
            TrajectoryBody::Waypoints { .. } => "waypoints",
            TrajectoryBody::Fourier { .. } => "fourier",
            TrajectoryBody::Program { .. } => "program",
        }
    }

    /// Build the trajectory (parameter checks, and at most [`MAX_TRAJECTORY_DURATION_S`]; the
    /// path is validated against the robot later).
    pub fn to_trajectory(&self) -> Result<Trajectory, RequestError> {
        let trajectory = self.build()?;
        let duration_s = trajectory.duration_s();
        if !(duration_s.is_finite() && duration_s <= MAX_TRAJECTORY_DURATION_S) {
            return Err(RequestError::new(
                "invalid_trajectory",
                format!(
                    "the path would take {duration_s:.1} s; at most {MAX_TRAJECTORY_DURATION_S} s (raise the speed or shorten the path)"
                ),
            ));
        }
        Ok(trajectory)
    }

    fn build(&self) -> Result<Trajectory, RequestError> {
        if let TrajectoryBody::Waypoints { points, .. } = self
            && points.len() > MAX_WAYPOINTS
        {
            return Err(RequestError::new(
                "invalid_trajectory",
                format!("{} waypoints; at most {MAX_WAYPOINTS}", points.len()),
            )
            .with_field("points"));
        }
        let limits = |vmax: f64, amax: f64, jmax: f64| MotionLimits {
            max_velocity: vmax,
            max_acceleration: amax,
            max_jerk: jmax,
        };
        match self {
            TrajectoryBody::PaperLine { .. } => Ok(Trajectory::Line(LinePath::paper())),
            TrajectoryBody::PaperCircle { .. } => Ok(Trajectory::Circle(CirclePath::paper())),
            TrajectoryBody::Line {
                from,
                to,
                vmax,
                amax,
                jmax,
                ..
            } => LinePath::new(
                point("from", *from)?,
                point("to", *to)?,
                &limits(*vmax, *amax, *jmax),
            )
            .map(Trajectory::Line)
            .map_err(trajectory_error),
            TrajectoryBody::Circle {
                center,
                start,
                speed,
                turns,
                direction,
                amax,
                jmax,
                ..
            } => {
                let direction = match direction.as_deref() {
                    None | Some("ccw") => Direction::Ccw,
                    Some("cw") => Direction::Cw,
                    Some(other) => {
                        return Err(RequestError::new(
                            "invalid_trajectory",
                            format!("`direction` must be \"ccw\" or \"cw\", got {other:?}"),
                        )
                        .with_field("direction"));
                    }
                };
                CirclePath::new(
                    point("center", *center)?,
                    point("start", *start)?,
                    *speed,
                    turns.unwrap_or(1.0),
                    direction,
                    CircleStart::Ramp {
                        max_acceleration: amax.unwrap_or(10.0),
                        max_jerk: jmax.unwrap_or(400.0),
                    },
                )
                .map(Trajectory::Circle)
                .map_err(trajectory_error)
            }
            TrajectoryBody::Waypoints {
                points,
                vmax,
                amax,
                jmax,
                ..
            } => {
                let pts = points
                    .iter()
                    .enumerate()
                    .map(|(i, p)| point(&format!("points[{i}]"), *p))
                    .collect::<Result<Vec<_>, _>>()?;
                WaypointPath::new(&pts, &limits(*vmax, *amax, *jmax))
                    .map(Trajectory::Waypoints)
                    .map_err(trajectory_error)
            }
            TrajectoryBody::Fourier {
                centre,
                period_s,
                periods,
                a,
                b,
                ..
            } => {
                let parameters = FourierParameters {
                    centre_m: point("centre", *centre)?.into(),
                    period_s: *period_s,
                    periods: *periods,
                    a_m_s: a.clone(),
                    b_m_s: b.clone(),
                };
                // The control core names its own fields (`a_m_s[2]`); the request's are `a[2]`.
                let rename = |field: String| {
                    [("a_m_s", "a"), ("b_m_s", "b"), ("centre_m", "centre")]
                        .iter()
                        .find_map(|(core, body)| {
                            field.strip_prefix(core).map(|rest| format!("{body}{rest}"))
                        })
                        .unwrap_or(field)
                };
                FourierPath::new(&parameters)
                    .map(Trajectory::Fourier)
                    .map_err(|e| match e {
                        TrajectoryError::Invalid { field, reason } => TrajectoryError::Invalid {
                            field: rename(field),
                            reason: reason.replace("`a_m_s`", "`a`"),
                        },
                        other => other,
                    })
                    .map_err(trajectory_error)
            }
            // The station holds programs: the trajectory route looks them up by id.
            TrajectoryBody::Program { program, .. } => Err(RequestError::new(
                "invalid_trajectory",
                format!("program {program:?} is loaded through the station's programs"),
            )
            .with_field("program")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nct_gains_take_numbers_or_pairs_and_name_a_bad_field() {
        let body: ControllerBody = serde_json::from_str(
            r#"{"kind":"nct","gains":{"kp":4000,"kd":[30,31],"d1":0.001,"d2":0.01,"a1":0.7,"a2":1.2}}"#,
        )
        .unwrap();
        let ControllerGains::Nct(axes) = body.to_gains().unwrap() else {
            panic!("nct")
        };
        assert_eq!((axes[0].kp, axes[1].kd), (4000.0, 31.0));
        let bad: ControllerBody = serde_json::from_str(
            r#"{"kind":"nct","gains":{"kp":4000,"kd":30,"d1":0.001,"d2":0.01,"a1":2,"a2":1.2}}"#,
        )
        .unwrap();
        let e = bad.to_gains().unwrap_err();
        assert_eq!(e.field.as_deref(), Some("gains.a1"));
        assert_eq!(e.code, "invalid_gains");
        assert!(
            serde_json::from_str::<ControllerBody>(
                r#"{"kind":"ct","gains":{"klp":1,"kld":1,"extra":1}}"#
            )
            .is_err()
        );
        for g in [
            ControllerGains::NCT_PAPER_1,
            ControllerGains::CT_PAPER,
            ControllerGains::default_for(ControllerKind::Npd),
            ControllerGains::default_for(ControllerKind::Pd),
            ControllerGains::default_for(ControllerKind::Apd),
        ] {
            assert_eq!(ControllerBody::from_gains(&g).to_gains().unwrap(), g);
        }
    }

    /// Issue 16: an empty gain field reached the server as 0 and was applied as kp = 0.
    #[test]
    fn regression_a_zero_gain_was_applied() {
        for (body, field) in [
            (
                r#"{"kind":"nct","gains":{"kp":0,"kd":30,"d1":0.001,"d2":0.01,"a1":0.7,"a2":1.2}}"#,
                "gains.kp",
            ),
            (
                r#"{"kind":"nct","gains":{"kp":4000,"kd":0,"d1":0.001,"d2":0.01,"a1":0.7,"a2":1.2}}"#,
                "gains.kd",
            ),
            (r#"{"kind":"ct","gains":{"klp":0,"kld":20}}"#, "gains.klp"),
            (r#"{"kind":"ct","gains":{"klp":100,"kld":0}}"#, "gains.kld"),
            (r#"{"kind":"pd","gains":{"kp":0,"kd":1}}"#, "gains.kp"),
            (r#"{"kind":"apd","gains":{"kp":1,"kd":0}}"#, "gains.kd"),
        ] {
            let parsed: ControllerBody = serde_json::from_str(body).unwrap();
            let e = parsed.to_gains().unwrap_err();
            assert_eq!(e.field.as_deref(), Some(field), "{body}: {e:?}");
        }
        for kind in [ControllerKind::Nct, ControllerKind::Ct, ControllerKind::Pd] {
            for (name, min, _) in gain_bounds(kind) {
                if ["kp", "kd", "klp", "kld"].contains(&name) {
                    assert!(min > 0.0, "{kind:?} {name}");
                }
            }
        }
    }

    #[test]
    fn trajectories_parse_with_their_defaults() {
        let t: TrajectoryBody = serde_json::from_str(r#"{"kind":"paper-circle"}"#).unwrap();
        assert!(t.approach());
        assert_eq!(
            t.to_trajectory().unwrap(),
            Trajectory::Circle(CirclePath::paper())
        );
        let t: TrajectoryBody = serde_json::from_str(
            r#"{"kind":"circle","center":[0.29,0.25],"start":[0.29,0.3],"speed":0.3,"turns":0.5,"direction":"cw","approach":false}"#,
        )
        .unwrap();
        assert!(!t.approach());
        assert!(t.to_trajectory().is_ok());
        let t: TrajectoryBody = serde_json::from_str(
            r#"{"kind":"line","from":[0.25,0.2],"to":[0.3,0.2],"vmax":-1,"amax":1,"jmax":1}"#,
        )
        .unwrap();
        let e = t.to_trajectory().unwrap_err();
        assert_eq!(e.code, "invalid_trajectory");
        assert!(e.field.is_some(), "{e:?}");
        assert!(serde_json::from_str::<TrajectoryBody>(r#"{"kind":"spiral"}"#).is_err());
    }

    #[test]
    fn a_fourier_trajectory_parses_and_names_a_bad_field() {
        let t: TrajectoryBody = serde_json::from_str(
            r#"{"kind":"fourier","centre":[0.29,0.25],"period_s":2,"periods":3,"a":[[0.02,0.04],[-0.01,-0.02]],"b":[[0.03,0.01],[-0.03,-0.01]]}"#,
        )
        .unwrap();
        assert!(t.approach());
        assert_eq!(t.name(), "fourier");
        let trajectory = t.to_trajectory().unwrap();
        assert!(matches!(trajectory, Trajectory::Fourier(_)));
        assert!((trajectory.duration_s() - 6.0).abs() < 1e-12);
        assert!((trajectory.end_m() - Vector2::new(0.29, 0.25)).norm() < 1e-12);
        // Σ b ≠ 0 on y: the velocity would jump at the start.
        let t: TrajectoryBody = serde_json::from_str(
            r#"{"kind":"fourier","centre":[0.29,0.25],"period_s":2,"periods":3,"a":[[0.02,0.04],[-0.01,-0.02]],"b":[[0.03,0.01],[-0.03,0.0]],"approach":false}"#,
        )
        .unwrap();
        assert!(!t.approach());
        let e = t.to_trajectory().unwrap_err();
        assert_eq!(e.field.as_deref(), Some("b"), "{e:?}");
        assert_eq!(e.code, "invalid_trajectory");
        assert!(
            serde_json::from_str::<TrajectoryBody>(
                r#"{"kind":"fourier","centre":[0.29,0.25],"period_s":2,"a":[[0,0]],"b":[[0,0]]}"#
            )
            .is_err()
        );
    }
}
