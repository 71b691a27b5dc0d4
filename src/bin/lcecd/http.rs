//! `/healthz` (JSON; 200 without faults, 503 with) and `/metrics` (Prometheus
//! text) on the configured localhost address.

use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::{Context, Result};
use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::IntoResponse;
use axum::routing::get;
use axum::{Json, Router};
use lcec::daemon::health::Telemetry;
use tokio::sync::watch;

async fn healthz(State(telemetry): State<Arc<Telemetry>>) -> impl IntoResponse {
    let (healthy, body) = telemetry.health_json();
    (if healthy { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE }, Json(body))
}

async fn metrics(State(telemetry): State<Arc<Telemetry>>) -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], telemetry.prometheus())
}

/// Binds `bind` (failing at start if it cannot) and serves until `shutdown`.
pub async fn serve(
    bind: SocketAddr,
    telemetry: Arc<Telemetry>,
    mut shutdown: watch::Receiver<bool>,
) -> Result<tokio::task::JoinHandle<()>> {
    let listener = tokio::net::TcpListener::bind(bind).await.with_context(|| format!("health.bind = {bind}"))?;
    tracing::info!(%bind, "serving /healthz and /metrics");
    let app = Router::new().route("/healthz", get(healthz)).route("/metrics", get(metrics)).with_state(telemetry);
    Ok(tokio::spawn(async move {
        let stopped = async move {
            let _ = shutdown.wait_for(|stop| *stop).await;
        };
        if let Err(err) = axum::serve(listener, app).with_graceful_shutdown(stopped).await {
            tracing::error!("health server: {err}");
        }
    }))
}
