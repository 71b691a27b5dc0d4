//! lcec — online, target-free LiDAR–camera extrinsic calibration.
//!
//! The library is the pure core shared by the `lcec` toolbox, the `lcecd`
//! daemon and the web toolbox: values in, values out. File formats live in
//! [`io`]; everything else takes in-memory values.

#![forbid(unsafe_code)]

pub mod c3m;
pub mod calibrate;
pub mod capture_velocity;
pub mod cloud;
pub mod consistency;
pub mod daemon;
pub mod deskew;
pub mod drift;
pub mod edges;
pub mod follow;
pub mod geometry;
pub mod imgproc;
pub mod io;
pub mod judge;
pub mod lip;
pub mod local_covariance;
pub mod metrics;
pub mod odometry;
pub mod overlay;
pub mod pnp;
pub mod publish;
pub mod refine;
pub mod segment;
pub mod sim;
pub mod ui;
pub mod undistort;
