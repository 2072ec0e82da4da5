//! The event log: `GET /api/events` (filtered, newest last) and its exports
//! `/api/events.csv` and `/api/events.jsonl` (the same filters, as downloads). What happened to
//! the robot and who did it, kept with the runs across restarts (see
//! [`crate::recording::EventLog`]).

use axum::Json;
use axum::body::Body;
use axum::extract::{Query, State};
use axum::response::Response;
use serde::Deserialize;
use utoipa::IntoParams;

use super::runs::attachment;
use crate::api::SharedState;
use crate::api::error::{ApiError, ErrorBody};
use crate::api::error_sets::AuthErrors;
use crate::api::extract::Caller;
use crate::api::responses::EventPage;
use crate::recording::{EventFilter, EventLog, LoggedEvent};

/// `?kind=&since_seq=&limit=&q=` of the event log's routes.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub(super) struct EventsQuery {
    /// Only these kinds, comma-separated (`fault,reset`); a name also takes the kinds it
    /// begins (`lease` takes `lease-taken`, `lease-released`, `lease-taken-over`). The kinds:
    /// `server-started`, `server-stopping`, `mode-changed`, `fault`, `loop-died`,
    /// `gains-changed`, `trajectory-loaded`, `trajectory-done`, `enable`, `disable`, `start`,
    /// `stop`, `estop`, `reset`, `lease-taken`, `lease-taken-over`, `lease-released`,
    /// `job-started`, `job-ended`, `run-started`, `run-ended`.
    kind: Option<String>,
    /// Only events after this one (its `seq`), the oldest first up to `limit`: poll with the
    /// answer's `next_seq`. Without it, the newest `limit` events.
    since_seq: Option<u64>,
    /// At most this many: 1 to 10000 (default 500 for `/api/events`; every event kept for
    /// the exports).
    #[param(minimum = 1, maximum = 10000)]
    limit: Option<usize>,
    /// Only events whose kind, who or text contains this (any case).
    q: Option<String>,
}

/// The default page of `GET /api/events`.
const DEFAULT_LIMIT: usize = 500;

impl EventsQuery {
    fn filter(self, default_limit: usize) -> Result<EventFilter, ApiError> {
        let limit = self.limit.unwrap_or(default_limit);
        if !(1..=EventLog::CAPACITY).contains(&limit) {
            return Err(ApiError::bad_request(
                "invalid_query",
                format!("limit must be 1 to {}", EventLog::CAPACITY),
            )
            .with_field("limit"));
        }
        let kinds = self
            .kind
            .iter()
            .flat_map(|k| k.split(','))
            .map(str::trim)
            .filter(|k| !k.is_empty())
            .map(str::to_string)
            .collect();
        Ok(EventFilter {
            kinds,
            since_seq: self.since_seq,
            limit,
            text: self.q.filter(|q| !q.trim().is_empty()),
        })
    }
}

type QueryResult = Result<Query<EventsQuery>, axum::extract::rejection::QueryRejection>;

fn parsed(query: QueryResult, default_limit: usize) -> Result<EventFilter, ApiError> {
    let Query(query) = query.map_err(|e| ApiError::bad_request("invalid_query", e.body_text()))?;
    query.filter(default_limit)
}

/// The event log, filtered: mode changes, gain changes (who, the law and version, each gain
/// from → to), trajectories loaded, faults in engineering terms, stops, e-stops, resets (with
/// the person's name), the lease, jobs and runs. Kept with the runs, across restarts (the
/// newest 10 000). Newest last; `next_seq` is where to poll on from.
#[utoipa::path(get, path = "/api/events", tag = "events", params(EventsQuery),
    responses(
        (status = 200, description = "the events, oldest first (newest last)", body = EventPage),
        (status = 400, description = "a bad query (the field names it)", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn events(
    State(state): State<SharedState>,
    _caller: Caller,
    query: QueryResult,
) -> Result<Json<EventPage>, ApiError> {
    let filter = parsed(query, DEFAULT_LIMIT)?;
    Ok(Json(state.station.event_log.query(&filter)))
}

/// The event log as CSV (the same filters; every event kept by default): one row per event
/// with `seq`, `unix_ms`, `time_utc` (ISO 8601), `kind`, `who`, `text` and `details` (JSON).
#[utoipa::path(get, path = "/api/events.csv", tag = "events", params(EventsQuery),
    responses(
        (status = 200, description = "a CSV download, oldest event first", content_type = "text/csv", body = String),
        (status = 400, description = "a bad query (the field names it)", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn events_csv(
    State(state): State<SharedState>,
    _caller: Caller,
    query: QueryResult,
) -> Result<Response, ApiError> {
    export(
        &state,
        query,
        "text/csv; charset=utf-8",
        "trident-events.csv",
        |events| csv_of(events).map_err(ApiError::internal),
    )
}

/// The event log as JSON lines (the same filters; every event kept by default): one event
/// per line, as `GET /api/events` has them.
#[utoipa::path(get, path = "/api/events.jsonl", tag = "events", params(EventsQuery),
    responses(
        (status = 200, description = "a JSON-lines download, oldest event first", content_type = "application/jsonl", body = String),
        (status = 400, description = "a bad query (the field names it)", body = ErrorBody),
        AuthErrors,
    ))]
pub(super) async fn events_jsonl(
    State(state): State<SharedState>,
    _caller: Caller,
    query: QueryResult,
) -> Result<Response, ApiError> {
    export(
        &state,
        query,
        "application/jsonl",
        "trident-events.jsonl",
        |events| {
            let mut bytes = Vec::with_capacity(events.len() * 256);
            for e in events {
                serde_json::to_writer(&mut bytes, e).map_err(ApiError::internal)?;
                bytes.push(b'\n');
            }
            Ok(bytes)
        },
    )
}

/// The events the query selects (every one kept by default), written by `write` as a download
/// named `filename`.
fn export(
    state: &SharedState,
    query: QueryResult,
    content_type: &'static str,
    filename: &'static str,
    write: impl FnOnce(&[LoggedEvent]) -> Result<Vec<u8>, ApiError>,
) -> Result<Response, ApiError> {
    let filter = parsed(query, EventLog::CAPACITY)?;
    let bytes = write(&state.station.event_log.query(&filter).events)?;
    Ok(attachment(
        content_type,
        filename,
        Some(bytes.len() as u64),
        Body::from(bytes),
    ))
}

/// `events` as CSV with a header row.
fn csv_of(events: &[LoggedEvent]) -> Result<Vec<u8>, csv::Error> {
    let mut out = csv::Writer::from_writer(Vec::with_capacity(events.len() * 256));
    out.write_record([
        "seq", "unix_ms", "time_utc", "kind", "who", "text", "details",
    ])?;
    for e in events {
        out.write_record([
            e.seq.to_string(),
            e.unix_ms.to_string(),
            iso_utc(e.unix_ms),
            e.kind.clone(),
            e.who.clone().unwrap_or_default(),
            e.text.clone(),
            e.details.to_string(),
        ])?;
    }
    out.into_inner().map_err(|e| e.into_error().into())
}

/// `unix_ms` as ISO 8601 in UTC (`2026-05-09T07:29:33.186Z`).
fn iso_utc(unix_ms: u64) -> String {
    let (secs, ms) = (unix_ms / 1000, unix_ms % 1000);
    let (days, day_s) = (secs / 86_400, secs % 86_400);
    // Days since 1970-01-01 to the civil date (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}.{ms:03}Z",
        day_s / 3600,
        day_s % 3600 / 60,
        day_s % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_read_as_iso_8601_in_utc() {
        assert_eq!(iso_utc(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(iso_utc(951_782_400_123), "2000-02-29T00:00:00.123Z");
        assert_eq!(iso_utc(1_778_311_773_186), "2026-05-09T07:29:33.186Z");
    }
}
