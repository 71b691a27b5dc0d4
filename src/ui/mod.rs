//! The web toolbox: an HTTP server (axum) whose page and JSON API show a rig's
//! frames under the current extrinsic and change it — nudges, point pairs,
//! automatic calibration — with undo, redo and export.
//!
//! The page (`assets/`, embedded in the binary: no CDN, works offline over an
//! SSH tunnel) projects the LiDAR points itself, so a nudge costs one small API
//! call and a client-side redraw. The server keeps the state and does what
//! needs the core: LIP rendering, PnP from picked pairs, calibration (on its
//! own thread; the page polls), exports. Requests that write (`POST /api/save`)
//! need the session token printed at start; bodies are limited to
//! [`MAX_BODY`] and validated.

mod session;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Path, Query, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::json;

pub use session::{Axis, ExportFormat, Session, SessionError, UiFrame};

/// Largest accepted request body.
pub const MAX_BODY: usize = 64 * 1024;
/// The header that carries the session token.
pub const TOKEN_HEADER: &str = "x-lcec-token";

const INDEX_HTML: &str = include_str!("assets/index.html");
const APP_JS: &str = include_str!("assets/app.js");
/// The stylesheet both pages (toolbox and the daemon's live page) share.
pub const STYLE_CSS: &str = include_str!("assets/style.css");
/// The daemon's live page (served by `lcecd` beside `/healthz`).
pub const LIVE_HTML: &str = include_str!("assets/live.html");
pub const LIVE_JS: &str = include_str!("assets/live.js");

/// What the server shares between requests.
#[derive(Clone)]
pub struct UiState {
    session: Arc<Mutex<Session>>,
    token: Arc<str>,
    /// Where `POST /api/save` writes.
    save_path: Arc<PathBuf>,
}

impl UiState {
    pub fn new(session: Session, token: &str, save_path: PathBuf) -> Self {
        Self { session: Arc::new(Mutex::new(session)), token: token.into(), save_path: Arc::new(save_path) }
    }

    fn session(&self) -> std::sync::MutexGuard<'_, Session> {
        self.session.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// An API error: status and a message naming what was wrong.
struct ApiError(StatusCode, String);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        error_response(self.0, self.1)
    }
}

impl From<SessionError> for ApiError {
    fn from(err: SessionError) -> Self {
        let status = match err {
            SessionError::NoSuchFrame(_) | SessionError::NoSuchIteration(_) => StatusCode::NOT_FOUND,
            SessionError::Busy => StatusCode::CONFLICT,
            _ => StatusCode::BAD_REQUEST,
        };
        Self(status, err.to_string())
    }
}

type ApiResult<T> = Result<T, ApiError>;

// What both servers (this toolbox and lcecd's live page) share for their requests.

/// A PNG response that is never cached (the pictures follow the current extrinsic).
pub fn png_response(bytes: Vec<u8>) -> Response {
    ([(header::CONTENT_TYPE, "image/png"), (header::CACHE_CONTROL, "no-store")], bytes).into_response()
}

/// `{"error": message}` with `status`.
pub fn error_response(status: StatusCode, message: String) -> Response {
    (status, Json(json!({ "error": message }))).into_response()
}

/// A JSON request body as `T`; the error names the field path.
pub fn parse_json<T: serde::de::DeserializeOwned>(body: &[u8]) -> Result<T, String> {
    let mut deserializer = serde_json::Deserializer::from_slice(body);
    serde_path_to_error::deserialize(&mut deserializer)
        .map_err(|e| format!("request body: {}: {}", e.path(), e.inner()))
}

/// Whether the request carries `token` in [`TOKEN_HEADER`].
pub fn has_token(headers: &HeaderMap, token: &str) -> bool {
    headers.get(TOKEN_HEADER).and_then(|v| v.to_str().ok()) == Some(token)
}

/// A fresh session token: 128 random bits in hex.
pub fn random_token() -> String {
    use rand::Rng;
    format!("{:032x}", rand::rng().random::<u128>())
}

fn parse<T: serde::de::DeserializeOwned>(body: &Bytes) -> ApiResult<T> {
    parse_json(body).map_err(|reason| ApiError(StatusCode::BAD_REQUEST, reason))
}

/// The routes of the toolbox.
pub fn router(state: UiState) -> Router {
    Router::new()
        .route("/", get(|| async { ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], INDEX_HTML) }))
        .route("/app.js", get(|| async { ([(header::CONTENT_TYPE, "text/javascript; charset=utf-8")], APP_JS) }))
        .route("/style.css", get(|| async { ([(header::CONTENT_TYPE, "text/css; charset=utf-8")], STYLE_CSS) }))
        .route("/api/state", get(api_state))
        .route("/api/frame/{index}/image.png", get(frame_image))
        .route("/api/frame/{index}/points.bin", get(frame_points))
        .route("/api/frame/{index}/lip.png", get(frame_lip))
        .route("/api/iteration/{index}/{picture}", get(iteration_picture))
        .route("/api/export", get(export))
        .route("/api/nudge", post(nudge))
        .route("/api/set", post(set))
        .route("/api/undo", post(undo))
        .route("/api/redo", post(redo))
        .route("/api/reset", post(reset))
        .route("/api/pnp", post(pnp))
        .route("/api/calibrate", post(calibrate))
        .route("/api/save", post(save))
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .with_state(state)
}

/// Serves the toolbox on `bind` until the process ends.
pub async fn serve(bind: SocketAddr, state: UiState) -> std::io::Result<()> {
    let listener = tokio::net::TcpListener::bind(bind).await?;
    axum::serve(listener, router(state)).await
}

async fn api_state(State(state): State<UiState>) -> Json<serde_json::Value> {
    Json(state.session().state_json())
}

async fn frame_image(State(state): State<UiState>, Path(index): Path<usize>) -> ApiResult<Response> {
    Ok(png_response(state.session().image_png(index)?))
}

async fn frame_points(State(state): State<UiState>, Path(index): Path<usize>) -> ApiResult<Response> {
    let bytes = state.session().points_bin(index)?;
    Ok(([(header::CONTENT_TYPE, "application/octet-stream")], bytes).into_response())
}

async fn frame_lip(State(state): State<UiState>, Path(index): Path<usize>) -> ApiResult<Response> {
    Ok(png_response(state.session().lip_png(index)?))
}

async fn iteration_picture(
    State(state): State<UiState>,
    Path((index, picture)): Path<(usize, String)>,
) -> ApiResult<Response> {
    Ok(png_response(state.session().iteration_png(index, &picture)?))
}

#[derive(Deserialize)]
struct ExportQuery {
    format: String,
}

async fn export(State(state): State<UiState>, Query(query): Query<ExportQuery>) -> ApiResult<Response> {
    let format: ExportFormat = query.format.parse().map_err(|e| ApiError(StatusCode::BAD_REQUEST, e))?;
    let text = state.session().export(format);
    Ok(([(header::CONTENT_TYPE, "text/plain; charset=utf-8")], text).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NudgeRequest {
    axis: Axis,
    /// Degrees for roll/pitch/yaw, metres for x/y/z.
    amount: f64,
}

async fn nudge(State(state): State<UiState>, body: Bytes) -> ApiResult<Json<serde_json::Value>> {
    let request: NudgeRequest = parse(&body)?;
    let mut session = state.session();
    session.nudge(request.axis, request.amount)?;
    Ok(Json(session.state_json()))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SetRequest {
    #[serde(rename = "T_camera_lidar")]
    matrix: [[f64; 4]; 4],
}

async fn set(State(state): State<UiState>, body: Bytes) -> ApiResult<Json<serde_json::Value>> {
    let request: SetRequest = parse(&body)?;
    let mut session = state.session();
    session.set_matrix(&request.matrix)?;
    Ok(Json(session.state_json()))
}

async fn undo(State(state): State<UiState>) -> ApiResult<Json<serde_json::Value>> {
    let mut session = state.session();
    session.undo()?;
    Ok(Json(session.state_json()))
}

async fn redo(State(state): State<UiState>) -> ApiResult<Json<serde_json::Value>> {
    let mut session = state.session();
    session.redo()?;
    Ok(Json(session.state_json()))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ResetRequest {
    /// `initial` or `auto`.
    to: String,
}

async fn reset(State(state): State<UiState>, body: Bytes) -> ApiResult<Json<serde_json::Value>> {
    let request: ResetRequest = parse(&body)?;
    let mut session = state.session();
    session.reset(&request.to)?;
    Ok(Json(session.state_json()))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PnpRequest {
    frame: usize,
    /// Image pixel ↔ LIP pixel (the LIP at the current extrinsic names the 3D point).
    pairs: Vec<PnpPair>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PnpPair {
    image: [f64; 2],
    lip: [u32; 2],
}

async fn pnp(State(state): State<UiState>, body: Bytes) -> ApiResult<Json<serde_json::Value>> {
    let request: PnpRequest = parse(&body)?;
    let pairs: Vec<([f64; 2], [u32; 2])> = request.pairs.iter().map(|p| (p.image, p.lip)).collect();
    let mut session = state.session();
    let report = session.solve_pairs(request.frame, &pairs)?;
    let mut body = session.state_json();
    body["pnp"] = report;
    Ok(Json(body))
}

async fn calibrate(State(state): State<UiState>) -> ApiResult<Json<serde_json::Value>> {
    Session::start_calibration(&state.session)?;
    Ok(Json(state.session().state_json()))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SaveRequest {
    #[serde(default = "default_format")]
    format: String,
}

fn default_format() -> String {
    "json".into()
}

async fn save(State(state): State<UiState>, headers: HeaderMap, body: Bytes) -> ApiResult<Json<serde_json::Value>> {
    if !has_token(&headers, &state.token) {
        return Err(ApiError(
            StatusCode::UNAUTHORIZED,
            format!("saving needs the session token in the {TOKEN_HEADER} header"),
        ));
    }
    let request: SaveRequest = if body.is_empty() { SaveRequest { format: default_format() } } else { parse(&body)? };
    let format: ExportFormat = request.format.parse().map_err(|e| ApiError(StatusCode::BAD_REQUEST, e))?;
    let text = state.session().export(format);
    let path = match format {
        ExportFormat::Json => (*state.save_path).clone(),
        other => state.save_path.with_extension(other.extension()),
    };
    std::fs::write(&path, &text)
        .map_err(|e| ApiError(StatusCode::INTERNAL_SERVER_ERROR, format!("{}: {e}", path.display())))?;
    Ok(Json(json!({ "saved": path.display().to_string(), "format": request.format, "text": text })))
}
