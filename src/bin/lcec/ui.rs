//! `lcec ui`: the web toolbox on frame directories.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use lcec::io::extrinsic::read_extrinsic_json;
use lcec::io::frame::{read_ground_truth, Frame};
use lcec::ui::{Session, UiFrame, UiState, TOKEN_HEADER};

use crate::segmenter::SegmenterArgs;

#[derive(Args)]
pub struct UiArgs {
    /// Frame directories of one rig (DATA.md layout).
    #[arg(required = true)]
    pub frames: Vec<PathBuf>,
    /// Address to serve on; keep it on localhost and forward it over SSH.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// Token that saving requires (default: a random one, printed at start).
    #[arg(long)]
    pub token: Option<String>,
    /// Where "save" writes (default: extrinsic_ui.json in the first frame directory).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Initial extrinsic (default: the first frame's extrinsic_init.json, else the canonical pose).
    #[arg(long)]
    pub initial: Option<PathBuf>,
    /// What automatic calibration segments with.
    #[command(flatten)]
    pub segmenter: SegmenterArgs,
}

pub fn run(args: &UiArgs) -> Result<()> {
    let mut frames = Vec::new();
    let mut first_initial = None;
    for dir in &args.frames {
        let frame = Frame::load(dir)?;
        let truth = read_ground_truth(dir)?;
        first_initial = first_initial.or(Some(frame.initial));
        let name = dir.file_name().map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into_owned());
        frames.push(UiFrame { name, image: frame.image, cloud: frame.cloud, camera: frame.camera, truth });
    }
    let initial = match &args.initial {
        Some(path) => read_extrinsic_json(path)?,
        None => first_initial.flatten().unwrap_or_else(lcec::geometry::canonical_extrinsic),
    };
    let token = args.token.clone().unwrap_or_else(lcec::ui::random_token);
    let out = args.out.clone().unwrap_or_else(|| args.frames[0].join("extrinsic_ui.json"));
    let session = Session::new(frames, initial).with_segmenter(args.segmenter.load()?.into());
    let state = UiState::new(session, &token, out.clone());
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    runtime.block_on(async {
        let listener =
            tokio::net::TcpListener::bind(args.bind).await.with_context(|| format!("--bind {}", args.bind))?;
        say!(
            "lcec toolbox on http://{} (save writes {}; token {token}, header {TOKEN_HEADER})",
            args.bind,
            out.display()
        );
        axum::serve(listener, lcec::ui::router(state)).await.context("serving the toolbox")
    })
}
