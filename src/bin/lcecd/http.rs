//! The daemon's HTTP side on the configured localhost address: `/healthz`
//! (JSON; 200 without faults, 503 with), `/metrics` (Prometheus text), and the
//! live page — `/` with `/api/live` (state, drift plot, rates, decisions),
//! `/api/live/overlay.png` (the newest pair under the extrinsic in service) and
//! `POST /api/publish` (a manual extrinsic through the gate; token required).

use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::{Context, Result};
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use lcec::daemon::health::Telemetry;
use lcec::geometry::CameraModel;
use lcec::io::extrinsic::extrinsic_from_matrix;
use lcec::io::image::encode_png;
use lcec::overlay::{draw_overlay, OverlayParams};
use lcec::ui::{
    error_response as error, has_token, parse_json, png_response, LIVE_HTML, LIVE_JS, MAX_BODY, STYLE_CSS, TOKEN_HEADER,
};
use serde_json::json;
use tokio::sync::watch;

use crate::core::ManualRequest;

/// What the handlers share.
#[derive(Clone)]
pub struct Live {
    pub telemetry: Arc<Telemetry>,
    pub camera: CameraModel,
    pub token: Arc<str>,
    pub manual: std::sync::mpsc::Sender<ManualRequest>,
}

async fn healthz(State(live): State<Live>) -> impl IntoResponse {
    let (healthy, body) = live.telemetry.health_json();
    (if healthy { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE }, Json(body))
}

async fn metrics(State(live): State<Live>) -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], live.telemetry.prometheus())
}

async fn live_state(State(live): State<Live>) -> impl IntoResponse {
    Json(live.telemetry.live_json())
}

/// Renders off the runtime: projecting a window and encoding a PNG take tens of ms.
async fn overlay(State(live): State<Live>) -> Response {
    let rendered = tokio::task::spawn_blocking(move || {
        let frame = live.telemetry.live_frame()?;
        let extrinsic = live.telemetry.core()?.service.extrinsic;
        let image = draw_overlay(&frame.image, &live.camera, &extrinsic, &frame.cloud, &OverlayParams::default());
        Some(encode_png(&image::DynamicImage::ImageRgb8(image)))
    })
    .await;
    match rendered {
        Ok(Some(png)) => png_response(png),
        _ => error(StatusCode::NOT_FOUND, "no synchronised pair yet".into()),
    }
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct PublishRequest {
    #[serde(rename = "T_camera_lidar")]
    matrix: [[f64; 4]; 4],
}

async fn publish(State(live): State<Live>, headers: HeaderMap, body: Bytes) -> Response {
    if !has_token(&headers, &live.token) {
        return error(StatusCode::UNAUTHORIZED, format!("publishing needs the token in the {TOKEN_HEADER} header"));
    }
    let request: PublishRequest = match parse_json(&body) {
        Ok(request) => request,
        Err(reason) => return error(StatusCode::BAD_REQUEST, reason),
    };
    let extrinsic = match extrinsic_from_matrix(&nalgebra::Matrix4::from_fn(|r, c| request.matrix[r][c])) {
        Ok(extrinsic) => extrinsic,
        Err(reason) => return error(StatusCode::BAD_REQUEST, format!("T_camera_lidar: {reason}")),
    };
    let (reply, answer) = tokio::sync::oneshot::channel();
    if live.manual.send(ManualRequest { extrinsic, reply }).is_err() {
        return error(StatusCode::SERVICE_UNAVAILABLE, "the core has stopped".into());
    }
    match answer.await {
        Ok(Ok(())) => (
            StatusCode::ACCEPTED,
            Json(json!({ "status": "validating", "note": "the gate's decision appears in /api/live decisions and on the events service" })),
        )
            .into_response(),
        Ok(Err(reason)) => error(StatusCode::CONFLICT, reason),
        Err(_) => error(StatusCode::SERVICE_UNAVAILABLE, "the core has stopped".into()),
    }
}

/// Binds `bind` (failing at start if it cannot) and serves until `shutdown`.
pub async fn serve(
    bind: SocketAddr,
    live: Live,
    mut shutdown: watch::Receiver<bool>,
) -> Result<tokio::task::JoinHandle<()>> {
    let listener = tokio::net::TcpListener::bind(bind).await.with_context(|| format!("health.bind = {bind}"))?;
    tracing::info!(%bind, "serving /healthz, /metrics and the live page");
    let app = Router::new()
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics))
        .route("/", get(|| async { ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], LIVE_HTML) }))
        .route("/live.js", get(|| async { ([(header::CONTENT_TYPE, "text/javascript; charset=utf-8")], LIVE_JS) }))
        .route("/style.css", get(|| async { ([(header::CONTENT_TYPE, "text/css; charset=utf-8")], STYLE_CSS) }))
        .route("/api/live", get(live_state))
        .route("/api/live/overlay.png", get(overlay))
        .route("/api/publish", post(publish))
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .with_state(live);
    Ok(tokio::spawn(async move {
        let stopped = async move {
            let _ = shutdown.wait_for(|stop| *stop).await;
        };
        if let Err(err) = axum::serve(listener, app).with_graceful_shutdown(stopped).await {
            tracing::error!("health server: {err}");
        }
    }))
}
