//! `GET /api/alarms`: every fault latched since the server started, who cleared it, and the
//! safety limits in effect.

use axum::Json;
use axum::extract::State;

use crate::api::SharedState;
use crate::api::error_sets::AuthErrors;
use crate::api::extract::Caller;
use crate::api::responses::AlarmsView;

/// Every fault latched since the server started (the newest 1000): when, what in engineering
/// terms (the value against its limit, for how long, the controller and gains in effect), the
/// reaction, and who cleared it when; and the safety limits the supervisor enforces now.
#[utoipa::path(get, path = "/api/alarms", tag = "state",
    responses(
        (status = 200, description = "the alarm list, oldest first, and the active limits", body = AlarmsView),
        AuthErrors,
    ))]
pub(super) async fn alarms(State(state): State<SharedState>, _caller: Caller) -> Json<AlarmsView> {
    let mut list = state.station.alarms.snapshot();
    // Each alarm links to the flight recorder's capture of its cycle.
    if let Some(book) = &state.station.captures {
        for alarm in &mut list.alarms {
            alarm.capture = book.flight_capture_at(alarm.loop_time_s);
        }
    }
    Json(AlarmsView {
        list,
        limits: state.station.limits_view(),
    })
}
