//! `lcec`: the calibration toolbox CLI.

/// `println!` that returns the write error instead of panicking, so a closed
/// pipe (`lcec eval … | head -1`) ends the command quietly.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout(), $($arg)*)?
    }};
}

mod bench;
mod bench_drift;
mod bench_landscape;
mod bench_recalibration;
#[cfg(feature = "sam")]
mod bench_sam;
mod bench_sightings;
mod calibrate;
mod camera;
mod demo;
mod eval;
mod export;
mod livox;
mod recording;
mod segmenter;
mod sim;
mod ui;
mod watch;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "lcec", version, about = "Online, target-free LiDAR–camera extrinsic calibration toolbox")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render a synthetic scene, calibrate it from the canonical pose and report against ground truth.
    Demo(demo::DemoArgs),
    /// Calibrate the LiDAR→camera extrinsic from frame directories, target-free.
    Calibrate(calibrate::CalibrateArgs),
    /// Write a synthetic frame directory with exact ground truth.
    Sim(sim::SimArgs),
    /// Compare an estimated extrinsic with a reference (paper, section IV-C).
    Eval(eval::EvalArgs),
    /// Inspect or convert Livox captures (pcap/pcapng) and recordings (LVX/LVX2).
    Livox(livox::LivoxArgs),
    /// List cameras and grab frames from V4L2, GenICam or replay sources.
    Camera(camera::CameraArgs),
    /// Subscribe to lcecd's extrinsic service and print one JSON line per message.
    Watch(watch::WatchArgs),
    /// Serve the web toolbox (visual checks, manual and automatic calibration) on frame directories.
    Ui(ui::UiArgs),
    /// Measure accuracy and speed (tables for the README).
    Bench(bench::BenchArgs),
    /// Convert an extrinsic JSON file to KITTI, ROS or URDF form.
    Export(export::ExportArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => demo::run(&args),
        Command::Calibrate(args) => calibrate::run(&args),
        Command::Sim(args) => sim::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Export(args) => export::run(&args),
        Command::Bench(args) => bench::run(&args),
        Command::Livox(args) => livox::run(&args),
        Command::Camera(args) => camera::run(&args),
        Command::Watch(args) => watch::run(&args),
        Command::Ui(args) => ui::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) if is_broken_pipe(&error) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}

fn is_broken_pipe(error: &anyhow::Error) -> bool {
    error.downcast_ref::<std::io::Error>().is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
}
