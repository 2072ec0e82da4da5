//! `/trident/state`: one control cycle as JSON — exactly a recorded run's row
//! ([`RunRow`], the CSV's columns by the same names), so a field plotted live in Foxglove, read
//! from a run's MCAP or from its CSV is the same number. JSON has no NaN: a value that is not
//! finite is `null`.

use crate::run_row::{COLUMNS, RunRow};

/// The schema's name (what Foxglove shows for the channel).
pub const SCHEMA_NAME: &str = "trident.State";

/// A field's JSON type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Integer,
    Number,
    Text,
}

/// Every field, in [`COLUMNS`] order, with its type and meaning (units in brackets).
const FIELDS: [(&str, Kind, &str); 27] = [
    ("seq", Kind::Integer, "cycle number since the loop started"),
    ("t", Kind::Number, "control time [s]"),
    ("mode", Kind::Text, "the supervisor's mode"),
    ("xd", Kind::Number, "reference x [m]"),
    ("yd", Kind::Number, "reference y [m]"),
    ("x", Kind::Number, "estimated x [m]"),
    ("y", Kind::Number, "estimated y [m]"),
    (
        "ex",
        Kind::Number,
        "tracking error x, desired - estimated [m]",
    ),
    (
        "ey",
        Kind::Number,
        "tracking error y, desired - estimated [m]",
    ),
    ("tau1", Kind::Number, "torque written, actuator 1 [N·m]"),
    ("tau2", Kind::Number, "torque written, actuator 2 [N·m]"),
    ("tau3", Kind::Number, "torque written, actuator 3 [N·m]"),
    ("V", Kind::Number, "Theorem 1's Lyapunov function V (NCT)"),
    (
        "gains_version",
        Kind::Integer,
        "version of the gains in effect",
    ),
    (
        "trajectory_version",
        Kind::Integer,
        "version of the trajectory in use (0: none)",
    ),
    ("vxd", Kind::Number, "reference velocity x [m/s]"),
    ("vyd", Kind::Number, "reference velocity y [m/s]"),
    ("axd", Kind::Number, "reference acceleration x [m/s²]"),
    ("ayd", Kind::Number, "reference acceleration y [m/s²]"),
    ("vx", Kind::Number, "estimated velocity x [m/s]"),
    ("vy", Kind::Number, "estimated velocity y [m/s]"),
    ("qa1", Kind::Number, "active joint angle 1 [rad]"),
    ("qa2", Kind::Number, "active joint angle 2 [rad]"),
    ("qa3", Kind::Number, "active joint angle 3 [rad]"),
    ("fault", Kind::Text, "the latched fault (none)"),
    ("flags", Kind::Integer, "sample flag bits"),
    (
        "period_error_us",
        Kind::Number,
        "this cycle's start minus its deadline [µs]",
    ),
];

/// The JSON schema of the state message.
pub fn schema() -> String {
    let properties: serde_json::Map<String, serde_json::Value> = FIELDS
        .iter()
        .map(|(name, kind, description)| {
            let ty = match kind {
                Kind::Integer => serde_json::json!("integer"),
                Kind::Number => serde_json::json!(["number", "null"]),
                Kind::Text => serde_json::json!("string"),
            };
            (
                name.to_string(),
                serde_json::json!({"type": ty, "description": description}),
            )
        })
        .collect();
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": SCHEMA_NAME,
        "description": "one control cycle of Trident (a recorded run's row)",
        "type": "object",
        "properties": properties,
        "required": COLUMNS,
    })
    .to_string()
}

/// Append one cycle's message to `buf` (cleared first; reuse it from cycle to cycle).
pub fn encode(row: &RunRow, buf: &mut Vec<u8>) {
    buf.clear();
    // A RunRow has no maps and no non-string keys: serialising it cannot fail.
    let _ = serde_json::to_writer(&mut *buf, row);
}

/// A state message back as a row (`null` read as NaN), exactly: the message is a flat object
/// whose strings are names (no commas, no escapes), so its fields are put in [`COLUMNS`] order
/// and parsed as a CSV row, whose number parsing is exact (serde_json's default float parsing
/// may miss the written value by a unit in the last place).
pub fn decode(bytes: &[u8]) -> Result<RunRow, String> {
    let text = std::str::from_utf8(bytes).map_err(|e| e.to_string())?;
    let inner = text
        .trim()
        .strip_prefix('{')
        .and_then(|t| t.strip_suffix('}'))
        .ok_or("not a JSON object")?;
    let mut fields = std::collections::HashMap::with_capacity(COLUMNS.len());
    for part in inner.split(',') {
        let (key, value) = part
            .split_once(':')
            .ok_or_else(|| format!("not a field: {part:?}"))?;
        let value = match value.trim() {
            "null" => "NaN",
            v => v.trim_matches('"'),
        };
        fields.insert(key.trim().trim_matches('"'), value);
    }
    let mut line = String::with_capacity(text.len());
    for (k, column) in COLUMNS.iter().enumerate() {
        if k > 0 {
            line.push(',');
        }
        line.push_str(
            fields
                .get(column)
                .ok_or_else(|| format!("no field {column:?}"))?,
        );
    }
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .from_reader(line.as_bytes());
    match reader.deserialize::<RunRow>().next() {
        Some(row) => row.map_err(|e| e.to_string()),
        None => Err("empty message".into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trident_runtime::{Mode, Sample};

    #[test]
    fn the_fields_are_the_csv_columns_in_order() {
        let names: Vec<&str> = FIELDS.iter().map(|f| f.0).collect();
        assert_eq!(names, COLUMNS);
        let schema: serde_json::Value = serde_json::from_str(&schema()).unwrap();
        assert_eq!(
            schema["properties"].as_object().unwrap().len(),
            COLUMNS.len()
        );
        assert_eq!(schema["properties"]["ex"]["type"][0], "number");
    }

    #[test]
    fn a_message_round_trips_exactly_and_non_finite_values_are_null() {
        let mut s = Sample {
            seq: 41,
            time_s: 0.082,
            mode: Mode::Running,
            lyapunov: 1.0 / 3.0,
            ..Sample::default()
        };
        s.error_m.x = -1.25e-6;
        s.torque_nm.z = f64::NAN;
        let row = RunRow::from_sample(&s);
        let mut buf = Vec::new();
        encode(&row, &mut buf);
        let text = std::str::from_utf8(&buf).unwrap();
        assert!(text.contains("\"tau3\":null"), "{text}");
        let back = decode(&buf).unwrap();
        assert!(back.tau3.is_nan());
        assert_eq!(RunRow { tau3: 0.0, ..back }, RunRow { tau3: 0.0, ..row });
    }
}
