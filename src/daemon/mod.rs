//! The always-on service's parts that are not calibration: persistence of the
//! extrinsic in service (more to come with the pipeline).

pub mod config;
pub mod state;
