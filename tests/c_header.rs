//! `include/lcec_extrinsic.h` describes exactly the Rust message layout: a C
//! program compiled against the header prints every field's offset and the sizes,
//! and they must equal Rust's.

use lcec::publish::{EventMessage, ExtrinsicMessage};
use std::mem::{offset_of, size_of};
use std::process::Command;

#[test]
fn the_c_header_matches_the_rust_layout() {
    let dir = tempfile::tempdir().unwrap();
    let fields = [
        ("lcec_extrinsic_message", "version", offset_of!(ExtrinsicMessage, version)),
        ("lcec_extrinsic_message", "status", offset_of!(ExtrinsicMessage, status)),
        ("lcec_extrinsic_message", "sequence", offset_of!(ExtrinsicMessage, sequence)),
        ("lcec_extrinsic_message", "sensor_time_ns", offset_of!(ExtrinsicMessage, sensor_time_ns)),
        ("lcec_extrinsic_message", "wall_time_ns", offset_of!(ExtrinsicMessage, wall_time_ns)),
        ("lcec_extrinsic_message", "t_camera_lidar", offset_of!(ExtrinsicMessage, t_camera_lidar)),
        ("lcec_extrinsic_message", "covariance", offset_of!(ExtrinsicMessage, covariance)),
        ("lcec_extrinsic_message", "drift_score", offset_of!(ExtrinsicMessage, drift_score)),
        ("lcec_extrinsic_message", "origin", offset_of!(ExtrinsicMessage, origin)),
        ("lcec_extrinsic_message", "reserved", offset_of!(ExtrinsicMessage, reserved)),
        ("lcec_extrinsic_message", "lidar_frame", offset_of!(ExtrinsicMessage, lidar_frame)),
        ("lcec_extrinsic_message", "camera_frame", offset_of!(ExtrinsicMessage, camera_frame)),
        ("lcec_event_message", "version", offset_of!(EventMessage, version)),
        ("lcec_event_message", "kind", offset_of!(EventMessage, kind)),
        ("lcec_event_message", "sequence", offset_of!(EventMessage, sequence)),
        ("lcec_event_message", "wall_time_ns", offset_of!(EventMessage, wall_time_ns)),
        ("lcec_event_message", "value", offset_of!(EventMessage, value)),
        ("lcec_event_message", "detail", offset_of!(EventMessage, detail)),
    ];
    let mut program =
        String::from("#include <stdio.h>\n#include <stddef.h>\n#include \"lcec_extrinsic.h\"\nint main(void) {\n");
    for (ty, field, _) in &fields {
        program.push_str(&format!("  printf(\"%zu\\n\", offsetof({ty}, {field}));\n"));
    }
    program.push_str(
        "  printf(\"%zu\\n%zu\\n\", sizeof(lcec_extrinsic_message), sizeof(lcec_event_message));\n  return 0;\n}\n",
    );
    std::fs::write(dir.path().join("layout.c"), program).unwrap();
    let include = concat!(env!("CARGO_MANIFEST_DIR"), "/include");
    let status = Command::new("cc")
        .args(["-std=c11", "-Wall", "-Werror", "-I", include, "-o"])
        .arg(dir.path().join("layout"))
        .arg(dir.path().join("layout.c"))
        .status()
        .expect("a C compiler (cc) runs");
    assert!(status.success(), "the header compiles");
    let output = Command::new(dir.path().join("layout")).output().unwrap();
    let printed: Vec<usize> = String::from_utf8(output.stdout).unwrap().lines().map(|l| l.parse().unwrap()).collect();
    let mut expected: Vec<usize> = fields.iter().map(|(.., offset)| *offset).collect();
    expected.extend([size_of::<ExtrinsicMessage>(), size_of::<EventMessage>()]);
    assert_eq!(printed, expected);
}
