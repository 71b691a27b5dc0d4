//! Decode throughput, points per second on one core: SDK1 type 2 and SDK2
//! type 1 into the caller-owned `PointBatch` (f32 x, y, z in metres +
//! reflectivity + tag + per-point time as per-packet runs, lengths validated,
//! counters kept), and
//! the `livox2` crate (zero-copy views) decoding the same SDK2 packets into the
//! same f32 output, in the same run. `cargo bench -p lcec-livox --bench decode`.

use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use lcec_livox::{sdk1, sdk2, PointBatch, RawReturn};

const PACKETS: usize = 1000;

fn returns() -> Vec<RawReturn> {
    (0..96)
        .map(|i| RawReturn {
            xyz_mm: [10_000 + i, -2_000 + 7 * i, 500],
            reflectivity: 20,
            tag: 0x10,
            ..Default::default()
        })
        .collect()
}

fn sdk2_packet() -> Vec<u8> {
    let mut packet = Vec::new();
    sdk2::encode_points(
        &sdk2::PointHeader::cartesian_high(0, 0),
        &sdk2::cartesian_high_records(&returns()),
        false,
        &mut packet,
    );
    packet
}

/// What a consumer of livox2 must write to get the same output: mm → m, per point.
#[derive(Default)]
struct Output {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    reflectivity: Vec<u8>,
}

/// `PACKETS` decodes of `packet` through livox2 into `out`, converting with `mm_to_m`.
#[inline(always)]
fn livox2_decode(packet: &[u8], out: &mut Output, mm_to_m: impl Fn(i32) -> f32) {
    for _ in 0..PACKETS {
        out.x.clear();
        out.y.clear();
        out.z.clear();
        out.reflectivity.clear();
        let packet = livox2::lidar_port::point_data::PointPacketRef::try_from_bytes(black_box(packet)).unwrap();
        if let livox2::lidar_port::point_data::CoordinateDataRef::CartesianHigh(points) = packet.data {
            for p in points {
                out.x.push(mm_to_m(p.x));
                out.y.push(mm_to_m(p.y));
                out.z.push(mm_to_m(p.z));
                out.reflectivity.push(p.reflectivity);
            }
        }
        black_box(&*out);
    }
}

fn decode(c: &mut Criterion) {
    let mut sdk1_packet = Vec::new();
    sdk1::encode_points(&sdk1::PointHeader::extended_cartesian(0), &returns(), &[], &mut sdk1_packet);
    let sdk2_packet = sdk2_packet();
    let mut group = c.benchmark_group("decode");
    group.throughput(Throughput::Elements((PACKETS * 96) as u64));
    let (mut batch, mut imu) = (PointBatch::default(), Vec::new());
    group.bench_function("lcec sdk1 type 2", |b| {
        b.iter(|| {
            for _ in 0..PACKETS {
                batch.clear();
                black_box(
                    sdk1::decode_points(black_box(&sdk1_packet), sdk1::MID70_POINT_INTERVAL_NS, &mut batch, &mut imu)
                        .unwrap(),
                );
            }
        })
    });
    group.bench_function("lcec sdk2 type 1", |b| {
        b.iter(|| {
            for _ in 0..PACKETS {
                batch.clear();
                black_box(sdk2::decode_points(black_box(&sdk2_packet), &mut batch, &mut imu).unwrap());
            }
        })
    });
    // livox2 twice: with the obvious f32 division, and with the f64 multiply
    // lcec uses (same f32 results), so the ratio measures the decoders, not
    // the arithmetic.
    let mut out = Output::default();
    group.bench_function("livox2 sdk2 type 1 (f32 / 1000)", |b| {
        b.iter(|| livox2_decode(&sdk2_packet, &mut out, |v| v as f32 / 1000.0))
    });
    group.bench_function("livox2 sdk2 type 1 (f64 * 1e-3)", |b| {
        b.iter(|| livox2_decode(&sdk2_packet, &mut out, |v| (v as f64 * 1e-3) as f32))
    });
    group.finish();
}

criterion_group!(benches, decode);
criterion_main!(benches);
