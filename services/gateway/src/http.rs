//! The HTTP side (axum): metrics, health, live state, settings and the live page.
//!
//! | route | answer |
//! |---|---|
//! | `GET /` | the live page (no external assets) |
//! | `GET /metrics` | Prometheus/OpenMetrics text |
//! | `GET /health` | each expected service's heartbeat age; 503 when one is stale or missing |
//! | `GET /api/v1/state` | every corner's latest state (the Zenoh JSON) |
//! | `GET /api/v1/events` | server-sent events: each published state (`state`) and fused vehicle state (`vehicle`) |
//! | `GET /api/v1/settings` | the effective settings, asked of observer and classifier |
//! | `PUT /api/v1/settings` | a partial change (bearer token); 200 with the effective settings once both acknowledged |
//!
//! One error type, [`ApiError`]: 4xx with a message for the caller's mistakes, 5xx for the
//! pipeline's (internal faults are logged and answered generically). Bodies are limited to
//! `body_limit_bytes`, requests to `request_timeout_ms` until the response starts.

use std::convert::Infallible;
use std::sync::Arc;

use axum::Router;
use axum::body::Body;
use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use futures_util::StreamExt;
use serde_json::{Value, json};
use tokio::sync::{oneshot, watch};
use tokio_stream::wrappers::BroadcastStream;
use tower_http::timeout::TimeoutLayer;

use crate::hub::{PageEvent, Shared, state_message};
use crate::model::{EffectiveSettings, ForwardError, SettingsCommand};
use crate::settings::{FieldError, apply_patch, settings_json};
use roadprof_proto::zenoh::{StateMessage, WIRE_VERSION, encode_vehicle};

/// The one error type of the HTTP edge.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// No or a wrong bearer token.
    #[error("{0}")]
    Unauthorized(String),
    /// Settings changes are disabled (no token configured).
    #[error("{0}")]
    Forbidden(String),
    /// The request is malformed.
    #[error("{0}")]
    BadRequest(String),
    /// The settings change has invalid fields; nothing changed.
    #[error("invalid settings; nothing was changed")]
    InvalidSettings(Vec<FieldError>),
    /// The body is over the limit.
    #[error("{0}")]
    PayloadTooLarge(String),
    /// The body is not JSON.
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// No such route.
    #[error("no such resource: {0}")]
    NotFound(String),
    /// A service refused a change the gateway found valid.
    #[error("{0}")]
    BadGateway(String),
    /// A service is not running or did not answer in time.
    #[error("{0}")]
    Unavailable(String),
    /// A fault of the gateway itself (logged, not shown).
    #[error("internal error")]
    Internal(String),
}

impl ApiError {
    fn status(&self) -> StatusCode {
        match self {
            ApiError::Unauthorized(_) => StatusCode::UNAUTHORIZED,
            ApiError::Forbidden(_) => StatusCode::FORBIDDEN,
            ApiError::BadRequest(_) | ApiError::InvalidSettings(_) => StatusCode::BAD_REQUEST,
            ApiError::PayloadTooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::BadGateway(_) => StatusCode::BAD_GATEWAY,
            ApiError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }
}

impl From<ForwardError> for ApiError {
    fn from(e: ForwardError) -> Self {
        match e {
            // The service checks what the gateway cannot (limits that depend on the sample
            // rate, what is live-tunable): a refusal is the caller's invalid value.
            ForwardError::Refused { field, reason, .. } if !field.is_empty() => {
                ApiError::InvalidSettings(vec![FieldError {
                    field,
                    message: reason,
                }])
            }
            ForwardError::Refused { .. } => ApiError::BadGateway(e.to_string()),
            ForwardError::Unavailable { .. } => ApiError::Unavailable(e.to_string()),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        let body = match &self {
            ApiError::InvalidSettings(fields) => {
                json!({ "error": self.to_string(), "fields": fields })
            }
            ApiError::Internal(detail) => {
                tracing::error!(%detail, "internal error answering a request");
                json!({ "error": self.to_string() })
            }
            other => json!({ "error": other.to_string() }),
        };
        let mut response = (status, axum::Json(body)).into_response();
        if status == StatusCode::UNAUTHORIZED {
            response.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static("Bearer realm=\"roadprof\""),
            );
        }
        response
    }
}

/// The application: every route over the shared state, testable without a socket.
pub fn app(shared: Arc<Shared>, shutdown: watch::Receiver<bool>) -> Router {
    let timeout = shared.config.request_timeout();
    Router::new()
        .route("/", get(page))
        .route("/metrics", get(metrics))
        .route("/health", get(health))
        .route("/api/v1/state", get(state))
        .route("/api/v1/events", get(events))
        .route("/api/v1/settings", get(get_settings).put(put_settings))
        .fallback(not_found)
        .with_state(AppState { shared, shutdown })
        .layer(TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            timeout,
        ))
}

#[derive(Clone)]
struct AppState {
    shared: Arc<Shared>,
    shutdown: watch::Receiver<bool>,
}

async fn not_found(req: Request) -> ApiError {
    ApiError::NotFound(format!("{} {}", req.method(), req.uri().path()))
}

async fn page(State(app): State<AppState>) -> Html<String> {
    Html(crate::page::render(&app.shared))
}

async fn metrics(State(app): State<AppState>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        app.shared.render_metrics(),
    )
        .into_response()
}

async fn health(State(app): State<AppState>) -> Response {
    let ages = app.shared.service_ages();
    let all_fresh = ages.iter().all(|(_, _, fresh)| *fresh);
    let services: Vec<Value> = ages
        .iter()
        .map(|(k, age, fresh)| {
            json!({
                "service": k.name(),
                "heartbeat_age_s": age.map(|a| a.as_secs_f64()),
                "fresh": fresh,
            })
        })
        .collect();
    let body = json!({
        "status": if all_fresh { "ok" } else { "stale" },
        "stale_after_s": app.shared.config.health.stale_after_s,
        "services": services,
    });
    let status = if all_fresh {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    (status, axum::Json(body)).into_response()
}

/// The `GET /api/v1/state` body.
pub fn state_body(shared: &Shared) -> Value {
    let corners: Vec<StateMessage> = shared
        .states()
        .iter()
        .map(|s| state_message(shared.vehicle(), s))
        .collect();
    json!({ "v": WIRE_VERSION, "vehicle": shared.vehicle(), "corners": corners })
}

async fn state(State(app): State<AppState>) -> axum::Json<Value> {
    axum::Json(state_body(&app.shared))
}

async fn events(State(app): State<AppState>) -> impl IntoResponse {
    // Subscribe before reading the current states so nothing published in between is missed.
    let live = BroadcastStream::new(app.shared.events.subscribe());
    let mut current: Vec<PageEvent> = app
        .shared
        .states()
        .iter()
        .map(|s| PageEvent {
            kind: "state",
            json: Arc::from(app.shared.state_json(s)),
        })
        .collect();
    if let Some(m) = app.shared.vehicle_message() {
        current.push(PageEvent {
            kind: "vehicle",
            json: Arc::from(encode_vehicle(&m)),
        });
    }
    let mut shutdown = app.shutdown.clone();
    // The stream ends when the gateway stops, so graceful shutdown does not wait for browsers.
    let stop = async move {
        let _ = shutdown.wait_for(|stop| *stop).await;
    };
    let stream = futures_util::stream::iter(current.into_iter().map(Ok))
        // A slow page that fell behind skips what it missed rather than stalling the hub.
        .chain(live.filter_map(|m| async move { m.ok().map(Ok::<_, Infallible>) }))
        .map(|m: Result<PageEvent, Infallible>| {
            m.map(|e| Event::default().event(e.kind).data(&*e.json))
        })
        .take_until(stop);
    Sse::new(stream).keep_alive(KeepAlive::default())
}

async fn ask(
    shared: &Shared,
    make: impl FnOnce(oneshot::Sender<Result<EffectiveSettings, ForwardError>>) -> SettingsCommand,
) -> Result<EffectiveSettings, ApiError> {
    let (tx, rx) = oneshot::channel();
    let unavailable =
        |why: &str| ApiError::Unavailable(format!("observer/classifier settings: {why}"));
    let deadline = shared.config.settings_timeout();
    tokio::time::timeout(deadline, shared.settings.send(make(tx)))
        .await
        .map_err(|_| unavailable("busy"))?
        .map_err(|_| unavailable("the settings link is down"))?;
    match tokio::time::timeout(deadline, rx).await {
        Err(_) => Err(unavailable(&format!(
            "no acknowledgement within {} ms",
            deadline.as_millis()
        ))),
        Ok(Err(_)) => Err(unavailable("the settings link dropped the request")),
        Ok(Ok(answer)) => answer.map_err(ApiError::from),
    }
}

async fn get_settings(State(app): State<AppState>) -> Result<axum::Json<Value>, ApiError> {
    let effective = ask(&app.shared, |reply| SettingsCommand::Get { reply }).await?;
    Ok(axum::Json(settings_json(&effective)))
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

fn authorize(shared: &Shared, headers: &HeaderMap) -> Result<(), ApiError> {
    let Some(token) = &shared.token else {
        return Err(ApiError::Forbidden(
            "settings changes are disabled: no token configured (gateway.http.token or ROADPROF_TOKEN)".into(),
        ));
    };
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(str::trim);
    match given {
        None => Err(ApiError::Unauthorized(
            "missing bearer token (Authorization: Bearer <token>)".into(),
        )),
        Some(g) if constant_time_eq(g.as_bytes(), token.as_bytes()) => Ok(()),
        Some(_) => Err(ApiError::Unauthorized("wrong bearer token".into())),
    }
}

async fn read_json(req: Request, limit: usize) -> Result<Value, ApiError> {
    if let Some(ct) = req.headers().get(header::CONTENT_TYPE) {
        let ct = ct.to_str().unwrap_or("");
        if !ct.trim_start().starts_with("application/json") {
            return Err(ApiError::UnsupportedMediaType(format!(
                "content-type {ct:?}: expected application/json"
            )));
        }
    }
    let body: Body = req.into_body();
    let bytes = axum::body::to_bytes(body, limit).await.map_err(|e| {
        // The only failures reading a body are its length and the connection itself.
        let limit_hit = std::error::Error::source(&e)
            .is_some_and(|s| s.is::<http_body_util::LengthLimitError>());
        if limit_hit {
            ApiError::PayloadTooLarge(format!("body larger than {limit} bytes"))
        } else {
            ApiError::BadRequest(format!("could not read the body: {e}"))
        }
    })?;
    serde_json::from_slice(&bytes).map_err(|e| ApiError::BadRequest(format!("malformed JSON: {e}")))
}

async fn put_settings(
    State(app): State<AppState>,
    req: Request,
) -> Result<axum::Json<Value>, ApiError> {
    let shared = &app.shared;
    authorize(shared, req.headers())?;
    let patch = read_json(req, shared.config.http.body_limit_bytes).await?;
    // One change at a time: each is read-modify-write of the effective settings.
    let _guard = shared.settings_lock.lock().await;
    let current = ask(shared, |reply| SettingsCommand::Get { reply }).await?;
    let settings = apply_patch(&current, &patch).map_err(ApiError::InvalidSettings)?;
    let effective = ask(shared, |reply| SettingsCommand::Apply {
        settings: Box::new(settings),
        reply,
    })
    .await?;
    tracing::info!(change = %patch, "settings applied");
    Ok(axum::Json(settings_json(&effective)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::GatewayConfig;
    use crate::model::{Corner, Counters, ServiceKind};
    use crate::testing::{default_effective, settings_responder, state};
    use axum::http::Method;
    use roadprof_estimator::iso8608::IsoClass;
    use tower::ServiceExt;

    const TOKEN: &str = "s3cret-token";

    fn shared_with(config: GatewayConfig) -> Arc<Shared> {
        Shared::new("car-1", config, settings_responder(default_effective()))
    }

    fn shared() -> Arc<Shared> {
        let mut config = GatewayConfig::default();
        config.http.token = TOKEN.into();
        shared_with(config)
    }

    async fn call(
        shared: &Arc<Shared>,
        method: Method,
        uri: &str,
        headers: &[(&str, &str)],
        body: impl Into<Body>,
    ) -> (StatusCode, HeaderMap, String) {
        let (_stop, stop_rx) = watch::channel(false);
        let mut req = Request::builder().method(method).uri(uri);
        for (k, v) in headers {
            req = req.header(*k, *v);
        }
        let response = app(shared.clone(), stop_rx)
            .oneshot(req.body(body.into()).unwrap())
            .await
            .unwrap();
        let status = response.status();
        let headers = response.headers().clone();
        let bytes = axum::body::to_bytes(response.into_body(), 1 << 24)
            .await
            .unwrap();
        (status, headers, String::from_utf8(bytes.to_vec()).unwrap())
    }

    async fn get(shared: &Arc<Shared>, uri: &str) -> (StatusCode, String) {
        let (s, _, b) = call(shared, Method::GET, uri, &[], Body::empty()).await;
        (s, b)
    }

    async fn put_settings(
        shared: &Arc<Shared>,
        token: Option<&str>,
        body: &str,
    ) -> (StatusCode, Value) {
        let auth = token.map(|t| format!("Bearer {t}"));
        let mut headers = vec![("content-type", "application/json")];
        if let Some(a) = &auth {
            headers.push(("authorization", a.as_str()));
        }
        let (s, _, b) = call(
            shared,
            Method::PUT,
            "/api/v1/settings",
            &headers,
            body.to_string(),
        )
        .await;
        (s, serde_json::from_str(&b).unwrap_or(Value::String(b)))
    }

    fn feed_state(shared: &Shared, corner: Corner, class: Option<IsoClass>) {
        shared.record_state(&state(corner, 10, class));
    }

    #[tokio::test]
    async fn state_lists_every_corner_seen() {
        let s = shared();
        let (status, body) = get(&s, "/api/v1/state").await;
        assert_eq!(status, StatusCode::OK);
        let v: Value = serde_json::from_str(&body).unwrap();
        assert_eq!(v["corners"].as_array().unwrap().len(), 0);
        feed_state(&s, Corner::RR, Some(IsoClass::E));
        feed_state(&s, Corner::FL, None);
        let v: Value = serde_json::from_str(&get(&s, "/api/v1/state").await.1).unwrap();
        assert_eq!(v["v"], 1);
        assert_eq!(v["vehicle"], "car-1");
        let corners = v["corners"].as_array().unwrap();
        assert_eq!(corners.len(), 2);
        assert_eq!(corners[0]["corner"], "FL");
        assert_eq!(corners[0]["class"], Value::Null);
        assert_eq!(corners[1]["corner"], "RR");
        assert_eq!(corners[1]["class"], "E");
    }

    #[tokio::test]
    async fn metrics_in_openmetrics_text() {
        let s = shared();
        feed_state(&s, Corner::FR, Some(IsoClass::D));
        s.record_heartbeat(
            ServiceKind::Acquisition,
            Counters {
                samples: 1234,
                ..Counters::default()
            },
        );
        let (status, headers, body) = call(&s, Method::GET, "/metrics", &[], Body::empty()).await;
        assert_eq!(status, StatusCode::OK);
        assert!(
            headers[header::CONTENT_TYPE]
                .to_str()
                .unwrap()
                .starts_with("application/openmetrics-text")
        );
        assert!(body.contains("roadprof_class{corner=\"FR\"} 4\n"), "{body}");
        assert!(body.contains("roadprof_samples_total{service=\"acquisition\"} 1234\n"));
        assert!(body.contains("roadprof_service_up{service=\"acquisition\"} 1\n"));
        assert!(body.contains("roadprof_service_up{service=\"observer\"} 0\n"));
    }

    #[tokio::test]
    async fn health_is_503_until_every_service_beats() {
        let s = shared();
        let (status, body) = get(&s, "/health").await;
        assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE);
        let v: Value = serde_json::from_str(&body).unwrap();
        assert_eq!(v["status"], "stale");
        assert_eq!(v["services"][0]["heartbeat_age_s"], Value::Null);
        for k in crate::model::PIPELINE_SERVICES {
            s.record_heartbeat(k, Counters::default());
        }
        let (status, body) = get(&s, "/health").await;
        assert_eq!(status, StatusCode::OK, "{body}");
        let v: Value = serde_json::from_str(&body).unwrap();
        assert_eq!(v["status"], "ok");
        assert!(v["services"][2]["heartbeat_age_s"].as_f64().unwrap() >= 0.0);
    }

    #[tokio::test]
    async fn health_goes_stale() {
        let mut config = GatewayConfig::default();
        config.health.stale_after_s = 0.01;
        config.health.services = vec!["observer".into()];
        let s = shared_with(config);
        s.record_heartbeat(ServiceKind::Observer, Counters::default());
        // Wait (bounded) until the heartbeat has aged past 10 ms.
        let mut status = StatusCode::OK;
        for _ in 0..200 {
            tokio::time::sleep(std::time::Duration::from_millis(5)).await;
            status = get(&s, "/health").await.0;
            if status != StatusCode::OK {
                break;
            }
        }
        assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE);
    }

    #[tokio::test]
    async fn settings_get_and_change() {
        let s = shared();
        let (status, body) = get(&s, "/api/v1/settings").await;
        assert_eq!(status, StatusCode::OK);
        let v: Value = serde_json::from_str(&body).unwrap();
        assert_eq!(v["active"]["observer"], "kalman");
        let default = roadprof_estimator::methods::MethodSettings::default();
        assert_eq!(
            v["classifier"]["spatial"]["max_average_m"],
            default.classifier.spatial.max_average_m
        );

        let (status, v) = put_settings(
            &s,
            Some(TOKEN),
            r#"{"classifier":{"max_average_m":20},"observer":{"paper":{"lambda":0.999}}}"#,
        )
        .await;
        assert_eq!(status, StatusCode::OK, "{v}");
        assert_eq!(v["classifier"]["spatial"]["max_average_m"], 20.0);
        assert_eq!(v["observer"]["paper"]["lambda"], 0.999);
        // It stuck.
        let v: Value = serde_json::from_str(&get(&s, "/api/v1/settings").await.1).unwrap();
        assert_eq!(v["classifier"]["spatial"]["max_average_m"], 20.0);
    }

    #[tokio::test]
    async fn settings_need_the_token() {
        let s = shared();
        for token in [None, Some("wrong")] {
            let (status, v) =
                put_settings(&s, token, r#"{"observer":{"paper":{"lambda":0.95}}}"#).await;
            assert_eq!(status, StatusCode::UNAUTHORIZED);
            assert!(v["error"].as_str().unwrap().contains("token"));
        }
        let (_, headers, _) = call(&s, Method::PUT, "/api/v1/settings", &[], Body::empty()).await;
        assert!(headers.contains_key(header::WWW_AUTHENTICATE));
        // No token configured at all: changes are disabled.
        let none = shared_with(GatewayConfig::default());
        if none.token.is_none() {
            let (status, _) = put_settings(&none, Some("anything"), "{}").await;
            assert_eq!(status, StatusCode::FORBIDDEN);
        }
        let v: Value = serde_json::from_str(&get(&s, "/api/v1/settings").await.1).unwrap();
        assert_eq!(v["observer"]["paper"]["lambda"], 1.0);
    }

    #[tokio::test]
    async fn invalid_settings_name_every_field_and_change_nothing() {
        let s = shared();
        let before = get(&s, "/api/v1/settings").await.1;
        let (status, v) = put_settings(&s, Some(TOKEN), r#"{"observer":{"lambda":-3}}"#).await;
        assert_eq!(status, StatusCode::BAD_REQUEST);
        assert_eq!(v["fields"][0]["field"], "observer.kalman.lambda");
        let (status, v) = put_settings(
            &s,
            Some(TOKEN),
            r#"{"observer":{"paper":{"lambda":-3}},"classifier":{"spatial":{"block_m":-1,"max_average_m":20}}}"#,
        )
        .await;
        assert_eq!(status, StatusCode::BAD_REQUEST);
        let mut fields: Vec<&str> = v["fields"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f["field"].as_str().unwrap())
            .collect();
        fields.sort();
        assert_eq!(
            fields,
            ["classifier.spatial.block_m", "observer.paper.lambda"]
        );
        assert!(v["fields"][1]["message"].as_str().unwrap().contains("-3"));
        assert_eq!(get(&s, "/api/v1/settings").await.1, before);
    }

    #[tokio::test]
    async fn bad_input_is_4xx_with_a_message_and_serving_goes_on() {
        let s = shared();
        let big = format!(
            r#"{{"observer":{{"paper":{{"lambda":0.99{}}}}}}}"#,
            "9".repeat(20_000)
        );
        type Case<'a> = (&'a str, &'a [(&'a str, &'a str)], String, StatusCode);
        let cases: [Case; 5] = [
            ("oversized", &[], big, StatusCode::PAYLOAD_TOO_LARGE),
            (
                "malformed",
                &[],
                "{\"observer\": {".into(),
                StatusCode::BAD_REQUEST,
            ),
            (
                "unknown field",
                &[],
                r#"{"observer":{"paper":{"colour":1}}}"#.into(),
                StatusCode::BAD_REQUEST,
            ),
            (
                "not json",
                &[("content-type", "text/plain")],
                "lambda=1".into(),
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ),
            (
                "wrong type",
                &[],
                r#"{"observer":{"paper":{"n_q":"many"}}}"#.into(),
                StatusCode::BAD_REQUEST,
            ),
        ];
        let auth = format!("Bearer {TOKEN}");
        for (what, extra, body, expected) in cases {
            let mut headers = vec![("authorization", auth.as_str())];
            headers.extend_from_slice(extra);
            let (status, _, text) = call(&s, Method::PUT, "/api/v1/settings", &headers, body).await;
            assert_eq!(status, expected, "{what}: {text}");
            let v: Value = serde_json::from_str(&text).unwrap();
            assert!(!v["error"].as_str().unwrap().is_empty(), "{what}");
        }
        let (status, body) = get(&s, "/no/such/page").await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        assert!(body.contains("/no/such/page"));
        assert_eq!(get(&s, "/api/v1/state").await.0, StatusCode::OK);
    }

    #[tokio::test]
    async fn settings_unavailable_without_services() {
        let mut config = GatewayConfig::default();
        config.http.token = TOKEN.into();
        config.http.settings_timeout_ms = 50;
        // A link that never answers.
        let (tx, rx) = tokio::sync::mpsc::channel(8);
        let s = Shared::new("car-1", config, tx);
        let (status, body) = get(&s, "/api/v1/settings").await;
        assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE);
        assert!(body.contains("no acknowledgement within 50 ms"), "{body}");
        drop(rx);
        let (status, v) = put_settings(&s, Some(TOKEN), "{}").await;
        assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE, "{v}");
    }

    #[tokio::test]
    async fn page_shows_every_corner() {
        let s = shared();
        feed_state(&s, Corner::FL, Some(IsoClass::B));
        feed_state(&s, Corner::RL, Some(IsoClass::F));
        let (status, headers, body) = call(&s, Method::GET, "/", &[], Body::empty()).await;
        assert_eq!(status, StatusCode::OK);
        assert!(
            headers[header::CONTENT_TYPE]
                .to_str()
                .unwrap()
                .starts_with("text/html")
        );
        for (c, class) in [("FL", "B"), ("FR", "-"), ("RL", "F"), ("RR", "-")] {
            let needle = format!(r#"id="class-{c}">{class}</div>"#);
            assert!(body.contains(&needle), "{needle}");
        }
        // Self-contained: no external scripts, styles or fonts.
        assert!(!body.contains("http://") || !body.contains("src=\"http"));
        assert!(!body.contains("<link"));
        assert!(!body.contains("{{"));
    }

    #[tokio::test]
    async fn events_stream_current_then_live_and_end_on_shutdown() {
        let s = shared();
        feed_state(&s, Corner::FR, Some(IsoClass::C));
        s.record_vehicle(&roadprof_proto::VehicleState {
            class: roadprof_proto::class_to_wire(Some(roadprof_proto::WireClass::D)),
            gd_n0_m3: 1e-3,
            corners: 0b1111,
            flags: roadprof_proto::vehicle_flags::CLASS,
            ..Default::default()
        });
        let (stop, stop_rx) = watch::channel(false);
        let response = app(s.clone(), stop_rx)
            .oneshot(Request::get("/api/v1/events").body(Body::empty()).unwrap())
            .await
            .unwrap();
        assert_eq!(response.status(), StatusCode::OK);
        assert!(
            response.headers()[header::CONTENT_TYPE]
                .to_str()
                .unwrap()
                .starts_with("text/event-stream")
        );
        let mut body = response.into_body().into_data_stream();
        async fn next(
            b: &mut axum::body::BodyDataStream,
        ) -> Option<Result<axum::body::Bytes, axum::Error>> {
            tokio::time::timeout(std::time::Duration::from_secs(10), b.next())
                .await
                .unwrap()
        }
        let first = next(&mut body).await.unwrap().unwrap();
        let first = String::from_utf8(first.to_vec()).unwrap();
        assert!(first.starts_with("event: state\ndata: {"), "{first}");
        assert!(first.contains(r#""corner":"FR""#));
        // The car's latest fused state follows the corners' current states.
        let car = next(&mut body).await.unwrap().unwrap();
        let car = String::from_utf8(car.to_vec()).unwrap();
        assert!(car.starts_with("event: vehicle\ndata: {"), "{car}");
        assert!(car.contains(r#""class":"D""#), "{car}");
        s.events
            .send(PageEvent {
                kind: "state",
                json: Arc::from("{\"x\":1}"),
            })
            .unwrap();
        let live = next(&mut body).await.unwrap().unwrap();
        assert_eq!(&live[..], b"event: state\ndata: {\"x\":1}\n\n");
        s.events
            .send(PageEvent {
                kind: "vehicle",
                json: Arc::from("{\"y\":2}"),
            })
            .unwrap();
        let live = next(&mut body).await.unwrap().unwrap();
        assert_eq!(&live[..], b"event: vehicle\ndata: {\"y\":2}\n\n");
        stop.send(true).unwrap();
        assert!(next(&mut body).await.is_none());
    }
}
