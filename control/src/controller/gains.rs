//! The gains of each controller kind, their defaults (the paper's where it gives them) and
//! their validation. Gains are plain data, validated once, then swapped into a controller whole.

use serde::{Deserialize, Serialize};

use crate::npd::{GainError, NpdAxis, check_range};

/// Which control law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    /// Joint-space linear PD, one loop per actuator (kinematic control).
    Pd,
    /// Joint-space nonlinear PD.
    Npd,
    /// Task-space PD plus feed-forward of the model along the desired trajectory.
    Apd,
    /// Computed torque, paper eq. (21).
    Ct,
    /// Nonlinear computed torque, paper eq. (9) (the default: the paper's controller).
    #[default]
    Nct,
}

impl ControllerKind {
    /// All kinds, for listings.
    pub const ALL: [ControllerKind; 5] = [Self::Pd, Self::Npd, Self::Apd, Self::Ct, Self::Nct];

    /// Lower-case name as used in files and the API.
    pub fn name(self) -> &'static str {
        match self {
            Self::Pd => "pd",
            Self::Npd => "npd",
            Self::Apd => "apd",
            Self::Ct => "ct",
            Self::Nct => "nct",
        }
    }
}

/// Joint-space linear PD gains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointPdGains {
    /// Stiffness per actuator [N·m/rad].
    pub kp: [f64; 3],
    /// Damping per actuator [N·m·s/rad].
    pub kd: [f64; 3],
}

/// Task-space PD gains of APD (a force law, not multiplied by Me).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApdGains {
    /// Stiffness per axis [N/m].
    pub kp: [f64; 2],
    /// Damping per axis [N·s/m].
    pub kd: [f64; 2],
}

/// CT gains Klp, Kld (an acceleration law: multiplied by Me).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CtGains {
    /// Klp per axis [1/s²].
    pub klp: [f64; 2],
    /// Kld per axis [1/s].
    pub kld: [f64; 2],
}

/// The gains of one controller, which also selects the control law.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", content = "gains", rename_all = "lowercase")]
pub enum ControllerGains {
    /// Joint-space PD.
    Pd(JointPdGains),
    /// Joint-space NPD, one axis per actuator (errors in rad, rad/s; output N·m).
    Npd([NpdAxis; 3]),
    /// APD.
    Apd(ApdGains),
    /// CT.
    Ct(CtGains),
    /// NCT, one axis per task coordinate x, y (errors in m, m/s; output m/s², times Me).
    Nct([NpdAxis; 2]),
}

/// Allowed ranges of the linear gains `(min, max)`; positive (a zero gain cannot be meant).
pub const LINEAR_BOUNDS: [(&str, f64, f64); 6] = [
    ("pd.kp", 1e-3, 1e6),
    ("pd.kd", 1e-3, 1e4),
    ("apd.kp", 1e-3, 1e8),
    ("apd.kd", 1e-3, 1e6),
    ("ct.klp", 1e-3, 1e8),
    ("ct.kld", 1e-3, 1e5),
];

fn bound(name: &str) -> (f64, f64) {
    let (_, min, max) = LINEAR_BOUNDS
        .iter()
        .find(|(n, _, _)| *n == name)
        .expect("known bound");
    (*min, *max)
}

fn check_all<const N: usize>(
    field: &str,
    bound_name: &str,
    values: &[f64; N],
) -> Result<(), GainError> {
    let (min, max) = bound(bound_name);
    for (i, v) in values.iter().enumerate() {
        check_range(format!("{field}[{i}]"), *v, min, max)?;
    }
    Ok(())
}

impl ControllerGains {
    /// NCT with the paper's parameters 1.
    pub const NCT_PAPER_1: Self = Self::Nct([NpdAxis::PAPER_1; 2]);
    /// NCT with the paper's parameters 2.
    pub const NCT_PAPER_2: Self = Self::Nct([NpdAxis::PAPER_2; 2]);
    /// CT with the paper's gains Klp = 20000, Kld = 150.
    pub const CT_PAPER: Self = Self::Ct(CtGains {
        klp: [20000.0; 2],
        kld: [150.0; 2],
    });

    /// Sensible default gains of each kind: the paper's for CT and NCT; for the others, gains
    /// that give the same small-error bandwidth (about 140 rad/s) on the shipped robot.
    pub fn default_for(kind: ControllerKind) -> Self {
        match kind {
            ControllerKind::Pd => Self::Pd(JointPdGains {
                kp: [2500.0; 3],
                kd: [20.0; 3],
            }),
            ControllerKind::Npd => Self::Npd(
                [NpdAxis {
                    kp: 410.0,
                    kd: 31.0,
                    d1: 1.3e-3,
                    d2: 1.3e-2,
                    a1: 0.7,
                    a2: 1.1,
                }; 3],
            ),
            ControllerKind::Apd => Self::Apd(ApdGains {
                kp: [80_000.0; 2],
                kd: [600.0; 2],
            }),
            ControllerKind::Ct => Self::CT_PAPER,
            ControllerKind::Nct => Self::NCT_PAPER_1,
        }
    }

    /// The law these gains belong to.
    pub fn kind(&self) -> ControllerKind {
        match self {
            Self::Pd(_) => ControllerKind::Pd,
            Self::Npd(_) => ControllerKind::Npd,
            Self::Apd(_) => ControllerKind::Apd,
            Self::Ct(_) => ControllerKind::Ct,
            Self::Nct(_) => ControllerKind::Nct,
        }
    }

    /// Check every gain; the error names the first bad one (`kp[1]`, `a1[0]`, …).
    pub fn validate(&self) -> Result<(), GainError> {
        match self {
            Self::Pd(g) => {
                check_all("kp", "pd.kp", &g.kp)?;
                check_all("kd", "pd.kd", &g.kd)
            }
            Self::Apd(g) => {
                check_all("kp", "apd.kp", &g.kp)?;
                check_all("kd", "apd.kd", &g.kd)
            }
            Self::Ct(g) => {
                check_all("klp", "ct.klp", &g.klp)?;
                check_all("kld", "ct.kld", &g.kld)
            }
            Self::Npd(axes) => axes
                .iter()
                .enumerate()
                .try_for_each(|(i, a)| a.validate(&format!("[{i}]"))),
            Self::Nct(axes) => axes
                .iter()
                .enumerate()
                .try_for_each(|(i, a)| a.validate(&format!("[{i}]"))),
        }
    }
}
