//! The signals a capture may hold and trigger on: the numeric columns of a run's
//! `samples.csv` ([`RunRow`]), by the same names.

use serde::{Deserialize, Serialize};

use crate::run_row::RunRow;

/// One numeric column of the run CSV.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema)]
pub enum Signal {
    /// Reference x [m].
    #[serde(rename = "xd")]
    Xd,
    /// Reference y [m].
    #[serde(rename = "yd")]
    Yd,
    /// Estimated x [m].
    #[serde(rename = "x")]
    X,
    /// Estimated y [m].
    #[serde(rename = "y")]
    Y,
    /// Tracking error x [m].
    #[serde(rename = "ex")]
    Ex,
    /// Tracking error y [m].
    #[serde(rename = "ey")]
    Ey,
    /// Torque of actuator 1 [N·m].
    #[serde(rename = "tau1")]
    Tau1,
    /// Torque of actuator 2 [N·m].
    #[serde(rename = "tau2")]
    Tau2,
    /// Torque of actuator 3 [N·m].
    #[serde(rename = "tau3")]
    Tau3,
    /// Theorem 1's V.
    #[serde(rename = "V")]
    V,
    /// Reference velocity x [m/s].
    #[serde(rename = "vxd")]
    Vxd,
    /// Reference velocity y [m/s].
    #[serde(rename = "vyd")]
    Vyd,
    /// Reference acceleration x [m/s²].
    #[serde(rename = "axd")]
    Axd,
    /// Reference acceleration y [m/s²].
    #[serde(rename = "ayd")]
    Ayd,
    /// Estimated velocity x [m/s].
    #[serde(rename = "vx")]
    Vx,
    /// Estimated velocity y [m/s].
    #[serde(rename = "vy")]
    Vy,
    /// Active joint angle 1 [rad].
    #[serde(rename = "qa1")]
    Qa1,
    /// Active joint angle 2 [rad].
    #[serde(rename = "qa2")]
    Qa2,
    /// Active joint angle 3 [rad].
    #[serde(rename = "qa3")]
    Qa3,
    /// The cycle's period error [µs].
    #[serde(rename = "period_error_us")]
    PeriodErrorUs,
}

impl Signal {
    /// Every signal, in the run CSV's column order.
    pub const ALL: [Signal; 20] = [
        Signal::Xd,
        Signal::Yd,
        Signal::X,
        Signal::Y,
        Signal::Ex,
        Signal::Ey,
        Signal::Tau1,
        Signal::Tau2,
        Signal::Tau3,
        Signal::V,
        Signal::Vxd,
        Signal::Vyd,
        Signal::Axd,
        Signal::Ayd,
        Signal::Vx,
        Signal::Vy,
        Signal::Qa1,
        Signal::Qa2,
        Signal::Qa3,
        Signal::PeriodErrorUs,
    ];

    /// Its column name.
    pub fn name(self) -> &'static str {
        match self {
            Signal::Xd => "xd",
            Signal::Yd => "yd",
            Signal::X => "x",
            Signal::Y => "y",
            Signal::Ex => "ex",
            Signal::Ey => "ey",
            Signal::Tau1 => "tau1",
            Signal::Tau2 => "tau2",
            Signal::Tau3 => "tau3",
            Signal::V => "V",
            Signal::Vxd => "vxd",
            Signal::Vyd => "vyd",
            Signal::Axd => "axd",
            Signal::Ayd => "ayd",
            Signal::Vx => "vx",
            Signal::Vy => "vy",
            Signal::Qa1 => "qa1",
            Signal::Qa2 => "qa2",
            Signal::Qa3 => "qa3",
            Signal::PeriodErrorUs => "period_error_us",
        }
    }

    /// The signal named `name` (a column of the run CSV).
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }

    /// Its value in `row`.
    pub fn of(self, row: &RunRow) -> f64 {
        match self {
            Signal::Xd => row.xd,
            Signal::Yd => row.yd,
            Signal::X => row.x,
            Signal::Y => row.y,
            Signal::Ex => row.ex,
            Signal::Ey => row.ey,
            Signal::Tau1 => row.tau1,
            Signal::Tau2 => row.tau2,
            Signal::Tau3 => row.tau3,
            Signal::V => row.lyapunov,
            Signal::Vxd => row.vxd,
            Signal::Vyd => row.vyd,
            Signal::Axd => row.axd,
            Signal::Ayd => row.ayd,
            Signal::Vx => row.vx,
            Signal::Vy => row.vy,
            Signal::Qa1 => row.qa1,
            Signal::Qa2 => row.qa2,
            Signal::Qa3 => row.qa3,
            Signal::PeriodErrorUs => row.period_error_us,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run_row::COLUMNS;

    #[test]
    fn every_signal_is_a_column_of_the_run_csv_and_reads_its_field() {
        let mut text = RunRow::header_line();
        let sample = trident_runtime::Sample::default();
        let mut row = RunRow::from_sample(&sample);
        // A distinct value per signal, through the CSV and back.
        for (k, s) in Signal::ALL.into_iter().enumerate() {
            assert!(COLUMNS.contains(&s.name()), "{}", s.name());
            assert_eq!(Signal::parse(s.name()), Some(s));
            let v = k as f64 + 0.5;
            match s {
                Signal::Xd => row.xd = v,
                Signal::Yd => row.yd = v,
                Signal::X => row.x = v,
                Signal::Y => row.y = v,
                Signal::Ex => row.ex = v,
                Signal::Ey => row.ey = v,
                Signal::Tau1 => row.tau1 = v,
                Signal::Tau2 => row.tau2 = v,
                Signal::Tau3 => row.tau3 = v,
                Signal::V => row.lyapunov = v,
                Signal::Vxd => row.vxd = v,
                Signal::Vyd => row.vyd = v,
                Signal::Axd => row.axd = v,
                Signal::Ayd => row.ayd = v,
                Signal::Vx => row.vx = v,
                Signal::Vy => row.vy = v,
                Signal::Qa1 => row.qa1 = v,
                Signal::Qa2 => row.qa2 = v,
                Signal::Qa3 => row.qa3 = v,
                Signal::PeriodErrorUs => row.period_error_us = v,
            }
        }
        row.append_to(&mut text).unwrap();
        let back = crate::run_row::read_rows(text.as_bytes()).unwrap()[0];
        let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
        let line: Vec<&str> = text.lines().nth(1).unwrap().split(',').collect();
        for (k, s) in Signal::ALL.into_iter().enumerate() {
            assert_eq!(s.of(&back), k as f64 + 0.5, "{}", s.name());
            let column = header.iter().position(|h| *h == s.name()).unwrap();
            assert_eq!(line[column].parse::<f64>().unwrap(), k as f64 + 0.5);
        }
        assert_eq!(Signal::parse("mode"), None);
        assert_eq!(Signal::parse("seq"), None);
    }
}
