//! CSV files: parsing is pure (text in, rows out); writing goes to any `io::Write`.

use std::io::{self, Write};

use nalgebra::Vector3;

/// One row of a torque recording: `t,tau1,tau2,tau3`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TorqueRow {
    /// Time [s].
    pub t_s: f64,
    /// Torques [N·m].
    pub torque_nm: Vector3<f64>,
}

/// Why a CSV was rejected; the message names the line and column.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct CsvError(pub String);

/// Parse `t,tau1,tau2,tau3` (a header row naming those columns, in any order, other columns
/// ignored). Times must be finite and strictly increasing.
pub fn parse_torques(text: &str) -> Result<Vec<TorqueRow>, CsvError> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
    let (_, header) = lines
        .next()
        .ok_or_else(|| CsvError("empty file: expected a header `t,tau1,tau2,tau3`".into()))?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let column = |name: &str| {
        names
            .iter()
            .position(|n| *n == name)
            .ok_or_else(|| CsvError(format!("header has no column `{name}` (found: {header})")))
    };
    let idx = [
        column("t")?,
        column("tau1")?,
        column("tau2")?,
        column("tau3")?,
    ];
    let mut rows = Vec::new();
    for (n, line) in lines {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let mut values = [0.0; 4];
        for (k, &i) in idx.iter().enumerate() {
            let field = fields.get(i).ok_or_else(|| {
                CsvError(format!("line {}: missing column `{}`", n + 1, names[i]))
            })?;
            values[k] = field
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    CsvError(format!(
                        "line {}: `{}` is not a finite number: {field:?}",
                        n + 1,
                        names[i]
                    ))
                })?;
        }
        if let Some(last) = rows.last().map(|r: &TorqueRow| r.t_s)
            && values[0] <= last
        {
            return Err(CsvError(format!(
                "line {}: time {} does not increase (previous {last})",
                n + 1,
                values[0]
            )));
        }
        rows.push(TorqueRow {
            t_s: values[0],
            torque_nm: Vector3::new(values[1], values[2], values[3]),
        });
    }
    if rows.is_empty() {
        return Err(CsvError("no data rows".into()));
    }
    Ok(rows)
}

/// Write a header and rows of numbers.
pub fn write_table<W: Write>(
    out: &mut W,
    header: &[&str],
    rows: impl IntoIterator<Item = Vec<f64>>,
) -> io::Result<()> {
    writeln!(out, "{}", header.join(","))?;
    for row in rows {
        let mut first = true;
        for v in row {
            if !first {
                out.write_all(b",")?;
            }
            first = false;
            write!(out, "{v}")?;
        }
        out.write_all(b"\n")?;
    }
    Ok(())
}

/// Parse `X,Y` (two finite numbers) for a flag named `flag`.
pub fn parse_point(flag: &str, text: &str) -> Result<[f64; 2], CsvError> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let parsed: Vec<f64> = parts
        .iter()
        .filter_map(|p| p.parse::<f64>().ok())
        .filter(|v| v.is_finite())
        .collect();
    if parts.len() != 2 || parsed.len() != 2 {
        return Err(CsvError(format!(
            "--{flag} expects X,Y (two finite numbers in metres), got {text:?}"
        )));
    }
    Ok([parsed[0], parsed[1]])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn torques_parse_in_any_column_order() {
        let rows = parse_torques("tau3,t,tau1,tau2,extra\n3,0,1,2,x\n6,0.01,4,5,y\n").unwrap();
        assert_eq!(rows[1].t_s, 0.01);
        assert_eq!(rows[1].torque_nm, Vector3::new(4.0, 5.0, 6.0));
    }

    #[test]
    fn bad_rows_name_the_line() {
        let e = parse_torques("t,tau1,tau2,tau3\n0,1,2,3\n0.1,1,nan,3\n").unwrap_err();
        assert!(e.0.contains("line 3") && e.0.contains("tau2"), "{e}");
        let e = parse_torques("t,tau1,tau2,tau3\n0,1,2,3\n0,1,2,3\n").unwrap_err();
        assert!(e.0.contains("does not increase"), "{e}");
        let e = parse_torques("t,tau1,tau3\n0,1,2\n").unwrap_err();
        assert!(e.0.contains("tau2"), "{e}");
    }

    #[test]
    fn points_parse() {
        assert_eq!(parse_point("start", "0.29, 0.25").unwrap(), [0.29, 0.25]);
        assert!(parse_point("start", "0.29").is_err());
        assert!(parse_point("start", "a,b").is_err());
    }
}
