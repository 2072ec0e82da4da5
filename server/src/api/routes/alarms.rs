//! `GET /api/alarms`: every fault latched since the server started, and who cleared it.

use axum::Json;
use axum::extract::State;

use crate::api::SharedState;
use crate::api::alarms::AlarmsResponse;
use crate::api::error_sets::AuthErrors;
use crate::api::extract::Caller;

/// Every fault latched since the server started (the newest 1000): when, what, the reaction,
/// and who cleared it when.
#[utoipa::path(get, path = "/api/alarms", tag = "state",
    responses(
        (status = 200, description = "the alarm list, oldest first", body = AlarmsResponse),
        AuthErrors,
    ))]
pub(super) async fn alarms(
    State(state): State<SharedState>,
    _caller: Caller,
) -> Json<AlarmsResponse> {
    Json(state.station.alarms.snapshot())
}
