//! `lcecd`: the always-on calibration service. Its pipeline (Livox and camera
//! sources, drift monitor, recalibration gate, iceoryx2 publishing) is built in
//! its own issue; until then the binary says so instead of pretending to run.

use std::process::ExitCode;

fn main() -> ExitCode {
    if std::env::args().any(|a| a == "--version" || a == "-V") {
        println!("lcecd {}", env!("CARGO_PKG_VERSION"));
        return ExitCode::SUCCESS;
    }
    eprintln!("lcecd: the service pipeline is not implemented in this build yet; use `lcec` for offline work");
    ExitCode::FAILURE
}
