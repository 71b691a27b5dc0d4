//! The always-on service's parts that are not calibration, kept free of
//! sockets and threads where they can be: configuration, the pairing of
//! LiDAR windows with camera frames, the thinning hand-over queue, the
//! decision core (monitor → recalibrate → gate), persistence, and what
//! health and metrics report. The `lcecd` binary wires them to the drivers,
//! iceoryx2, HTTP and systemd.

pub mod config;
pub mod gate;
pub mod health;
pub mod queue;
pub mod state;
pub mod supervisor;
pub mod sync;
