//! `GET /api/connect`: where other tools find this robot — the live Foxglove view's address
//! and the layout to import, and the rerun sink — for the dashboard's Connect panel.

use axum::Json;
use axum::extract::State;
use serde::Serialize;
use utoipa::ToSchema;

use crate::api::SharedState;
use crate::api::error::ApiError;
use crate::api::error_sets::AuthErrors;
use crate::api::extract::Caller;
use crate::config::RerunTarget;

/// The live Foxglove view.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct FoxgloveConnect {
    /// Its WebSocket address (Foxglove: Open connection → Foxglove WebSocket).
    pub url: String,
    /// The shipped layout, served by this server (Foxglove: Layouts → Import from file).
    pub layout_path: String,
}

/// Where other tools connect.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ConnectResponse {
    /// The live Foxglove view, when it runs.
    pub foxglove: Option<FoxgloveConnect>,
    /// Where the rerun sink sends every cycle, in words, when it runs.
    pub rerun: Option<String>,
}

/// Where other tools (Foxglove, rerun) connect to this robot.
#[utoipa::path(get, path = "/api/connect", tag = "state",
    responses(
        (status = 200, description = "the addresses", body = ConnectResponse),
        AuthErrors,
    ))]
pub(super) async fn connect(
    State(state): State<SharedState>,
    _caller: Caller,
) -> Result<Json<ConnectResponse>, ApiError> {
    let station = &state.station;
    let rerun = match &station.config.rerun.target {
        RerunTarget::Off => None,
        RerunTarget::Spawn => Some("a rerun viewer this server started".to_string()),
        RerunTarget::Connect { url } => Some(format!("the viewer at {url}")),
        RerunTarget::Save { path } => Some(format!("the file {}", path.display())),
    };
    Ok(Json(ConnectResponse {
        foxglove: station.foxglove_addr.map(|addr| FoxgloveConnect {
            url: format!("ws://{addr}"),
            layout_path: "/trident-layout.json".into(),
        }),
        rerun,
    }))
}
