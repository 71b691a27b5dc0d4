//! Readers and writers of the formats lcec exchanges. Every reader reports bad
//! input as an [`Error`] naming the file and the line, byte offset or key.
//! Parsers take bytes or text and are pure; the `read_*` wrappers add the path.
pub mod datasets;
pub mod error;
pub mod extrinsic;
pub mod frame;
pub mod image;
pub mod intrinsics;
pub mod keyvalue;
pub mod kitti;
pub mod pcd;
pub mod raw_cloud;

pub use error::{Error, Location, ParseError, Result};
pub use frame::Frame;
