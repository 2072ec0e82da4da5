//! The OpenAPI 3 description served at `/api/openapi.json`.

use serde_json::{Value, json};

fn op(summary: &str, role: &str, body: Option<&str>, ok: &str, errors: &[u16]) -> Value {
    let mut responses = serde_json::Map::new();
    responses.insert(
        "200".into(),
        json!({"description": ok, "content": {"application/json": {"schema": {"type": "object"}}}}),
    );
    let mut all: Vec<u16> = vec![401, 403];
    all.extend_from_slice(errors);
    for code in all {
        let description = match code {
            400 => "malformed body (bad JSON, unknown field, wrong type)",
            401 => "no or unknown token",
            403 => "the role may not do this",
            404 => "no such thing",
            409 => {
                "refused: the lease is held by another client, or the robot's mode does not allow it"
            }
            413 => "body larger than the limit",
            415 => "not JSON",
            422 => {
                "values out of range (the message names the field, or the time and point of a path)"
            }
            429 => "rate limit; see Retry-After",
            503 => "the control loop did not answer",
            _ => "error",
        };
        responses.insert(
            code.to_string(),
            json!({"description": description, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}}),
        );
    }
    let mut o = json!({
        "summary": summary,
        "description": format!("Needs: {role}."),
        "responses": responses,
    });
    if let Some(schema) = body {
        o["requestBody"] = json!({"required": true, "content": {"application/json": {"schema": {"$ref": format!("#/components/schemas/{schema}")}}}});
    }
    o
}

fn per(n: usize) -> Value {
    json!({"oneOf": [{"type": "number"}, {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n}]})
}

fn point() -> Value {
    json!({"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2, "description": "[x, y] in metres"})
}

/// The document.
pub fn document() -> Value {
    let lease = "the operator token and the control lease (header X-Lease-Id)";
    let viewer = "any token (viewer or operator)";
    let npd = |n| {
        json!({"type": "object", "additionalProperties": false, "required": ["kp","kd","d1","d2","a1","a2"],
        "properties": {"kp": per(n), "kd": per(n), "d1": per(n), "d2": per(n), "a1": per(n), "a2": per(n)}})
    };
    let lin = |a: &str, b: &str, n| {
        json!({"type": "object", "additionalProperties": false, "required": [a, b],
        "properties": {a: per(n), b: per(n)}})
    };
    let controller_variant = |kind: &str, gains: Value| {
        json!({"type": "object", "additionalProperties": false,
        "required": ["kind", "gains"], "properties": {"kind": {"const": kind}, "gains": gains}})
    };
    let approach = json!({"type": "boolean", "default": true, "description": "prepend a jerk-limited move from the current position"});
    json!({
        "openapi": "3.0.3",
        "info": {
            "title": "Trident",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Control, monitoring and teleoperation of a three-chain planar parallel manipulator. Send `Authorization: Bearer TOKEN` on every request (the WebSocket also takes `?token=`). Errors have one shape: {\"error\": {\"code\", \"message\", \"field\"?}}. A refused request changes nothing."
        },
        "components": {
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}},
            "schemas": {
                "Error": {"type": "object", "required": ["error"], "properties": {"error": {"type": "object", "required": ["code", "message"], "properties": {
                    "code": {"type": "string"}, "message": {"type": "string"}, "field": {"type": "string"}}}}},
                "Controller": {"oneOf": [
                    controller_variant("nct", npd(2)),
                    controller_variant("npd", npd(3)),
                    controller_variant("ct", lin("klp", "kld", 2)),
                    controller_variant("apd", lin("kp", "kd", 2)),
                    controller_variant("pd", lin("kp", "kd", 3)),
                ]},
                "Trajectory": {"oneOf": [
                    {"type": "object", "additionalProperties": false, "required": ["kind"], "properties": {"kind": {"const": "paper-line"}, "approach": approach}},
                    {"type": "object", "additionalProperties": false, "required": ["kind"], "properties": {"kind": {"const": "paper-circle"}, "approach": approach}},
                    {"type": "object", "additionalProperties": false, "required": ["kind", "from", "to", "vmax", "amax", "jmax"], "properties": {
                        "kind": {"const": "line"}, "from": point(), "to": point(), "vmax": {"type": "number"}, "amax": {"type": "number"}, "jmax": {"type": "number"}, "approach": approach}},
                    {"type": "object", "additionalProperties": false, "required": ["kind", "center", "start", "speed"], "properties": {
                        "kind": {"const": "circle"}, "center": point(), "start": point(), "speed": {"type": "number"}, "turns": {"type": "number", "default": 1},
                        "direction": {"enum": ["ccw", "cw"], "default": "ccw"}, "amax": {"type": "number", "default": 10}, "jmax": {"type": "number", "default": 400}, "approach": approach}},
                    {"type": "object", "additionalProperties": false, "required": ["kind", "points", "vmax", "amax", "jmax"], "properties": {
                        "kind": {"const": "waypoints"}, "points": {"type": "array", "items": point(), "minItems": 2}, "vmax": {"type": "number"}, "amax": {"type": "number"}, "jmax": {"type": "number"}, "approach": approach}},
                ]},
                "Jog": {"type": "object", "additionalProperties": false, "required": ["velocity"], "properties": {"velocity": point()}},
                "Lease": {"type": "object", "additionalProperties": false, "properties": {"holder": {"type": "string", "maxLength": 64}}},
            }
        },
        "security": [{"bearer": []}],
        "paths": {
            "/healthz": {"get": op("Liveness", viewer, None, "ok", &[])},
            "/metrics": {"get": op("Prometheus metrics (text format)", viewer, None, "metrics", &[])},
            "/api/openapi.json": {"get": op("This document", viewer, None, "the document", &[])},
            "/api/state": {"get": op("The latest cycle, the lease, loop statistics", viewer, None, "state", &[])},
            "/api/robot": {"get": op("Geometry, limits and the workspace outline, for drawing", viewer, None, "robot", &[])},
            "/api/controller": {
                "get": op("Active controller, gains and version; every kind with its default gains and bounds", viewer, None, "controller", &[]),
                "put": op("Replace controller and gains atomically (bumpless, new version)", lease, Some("Controller"), "the new version", &[400, 409, 413, 415, 422, 429, 503]),
            },
            "/api/trajectory": {"post": {
                "parameters": [{"name": "dry_run", "in": "query", "schema": {"type": "boolean", "default": false}, "description": "validate and preview only (any token)"}],
                "summary": "Validate a path, preview it (points, duration, peak torque) and load it",
                "description": format!("Needs: {lease} (dry_run: {viewer})."),
                "requestBody": {"required": true, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Trajectory"}}}},
                "responses": op("", "", None, "preview (and version when loaded)", &[400, 409, 413, 415, 422, 429, 503])["responses"].clone(),
            }},
            "/api/motion/{action}": {"post": {
                "parameters": [{"name": "action", "in": "path", "required": true, "schema": {"enum": ["enable", "disable", "start", "stop", "estop", "reset"]}}],
                "summary": "Motion commands",
                "description": format!("enable, disable, start, reset need {lease}; stop and estop are accepted from {viewer}, never rate-limited, and cancel motion queued before them."),
                "responses": op("", "", None, "done, with the mode", &[404, 409, 429, 503])["responses"].clone(),
            }},
            "/api/jog": {"post": op("Jog at a task-space velocity (≤ 0.25 m/s); repeat as a heartbeat (stops 250 ms after the last)", lease, Some("Jog"), "ok", &[400, 409, 422, 429, 503])},
            "/api/lease": {
                "post": op("Take or renew (send X-Lease-Id) the control lease", "the operator token", Some("Lease"), "lease_id, holder, expires_in_s", &[400, 409, 429]),
                "delete": op("Release the lease (send X-Lease-Id)", "the operator token", None, "ok", &[409]),
            },
            "/api/runs": {"get": op("Recorded runs with summary metrics", viewer, None, "runs", &[])},
            "/api/runs/{id}": {"get": op("One run's manifest", viewer, None, "manifest", &[404])},
            "/api/runs/{id}/samples.csv": {"get": op("One run's samples as CSV", viewer, None, "CSV", &[404])},
            "/api/runs/{id}/recording.rrd": {"get": op("One run as a rerun recording (.rrd)", viewer, None, "the recording", &[404, 422, 501])},
            "/api/identify": {
                "post": op("Start the friction identification: the excitation's segments run as motion under the supervisor (body: centre_m, radius_m, speeds_m_s, max_acceleration_m_s2, all optional)", lease, None, "ok, segments", &[400, 403, 409, 422, 429]),
                "get": op("The identification's state (idle, running, done with the result, cancelled, failed)", viewer, None, "state, result", &[]),
            },
            "/api/snapshot.png": {"get": {
                "summary": "PNG of the robot now with the current run's trail and path (GPU, or the software driver)",
                "description": format!("Needs: {viewer}. The trail's colours run from 0 to the error in the X-Trident-Error-Scale-M header [m]."),
                "parameters": [
                    {"name": "width", "in": "query", "schema": {"type": "integer", "minimum": 1, "maximum": 4096, "default": 800}},
                    {"name": "height", "in": "query", "schema": {"type": "integer", "minimum": 1, "maximum": 4096, "default": 800}},
                ],
                "responses": {"200": {"description": "the image", "content": {"image/png": {}}}, "400": {"description": "size out of range"}, "401": {"description": "no token"}, "503": {"description": "no graphics adapter, or busy"}},
            }},
            "/api/runs/{id}/snapshot.png": {"get": {
                "summary": "PNG of a recorded run: its whole path and trail",
                "parameters": [
                    {"name": "id", "in": "path", "required": true, "schema": {"type": "string"}},
                    {"name": "width", "in": "query", "schema": {"type": "integer", "minimum": 1, "maximum": 4096, "default": 800}},
                    {"name": "height", "in": "query", "schema": {"type": "integer", "minimum": 1, "maximum": 4096, "default": 800}},
                ],
                "responses": {"200": {"description": "the image", "content": {"image/png": {}}}, "400": {"description": "size out of range"}, "404": {"description": "no such run"}, "503": {"description": "no graphics adapter, or busy"}},
            }},
            "/api/stream": {"get": {
                "summary": "WebSocket: state frames at rate_hz (default 50, up to 500) with per-interval error min/max, and events; send {\"type\":\"jog\",\"velocity\":[vx,vy]} to jog",
                "parameters": [
                    {"name": "token", "in": "query", "schema": {"type": "string"}},
                    {"name": "rate_hz", "in": "query", "schema": {"type": "number"}},
                    {"name": "lease_id", "in": "query", "schema": {"type": "string"}},
                ],
                "responses": {"101": {"description": "switching protocols"}, "400": {"description": "bad rate"}, "401": {"description": "no token"}, "403": {"description": "Origin not allowed"}},
            }},
        }
    })
}
